"""pi0 against RobustVLA under varying noise level (the paper's appendix, ``fig:noise_level_robustness``).

Both of Table 1's first-seed columns (its control "pi0" and "RobustVLA") meet action and
observation Gaussian noise at several unified levels (a share of each modality's largest allowed
value: action sigma = 2 x level, image sigma = 255 x level), episode ``i`` of a (task, level) with
the same init state and seed for both (paired). Level 0 is the clean cell, Table 1's own.

The paper reads a trend from its figure: the gain grows with severity, from +1.3 points at 0.5% to
+8.7 at 5% for actions and from +1.9 at 3.9% to +74.7 at 35% for images (:data:`PAPER_GAINS`).
Here that claim is a test: an episode-level logistic model

    logit P(success) = b0 + b1 robust + b2 level + b3 robust x level + task effects,

tested by the likelihood ratio of the models with and without the interaction (it stays valid
when a policy succeeds at every episode of a level). The claim is b3 > 0 (:func:`interaction_test`). :func:`interaction_power` gives
the chance that this many pairs detect an effect of the paper's size, by simulation.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from robustvla.eval.costs import COST_EPISODE_COLUMNS
from robustvla.eval.stats import mcnemar_exact, paired_proportion_difference, wilson_interval
from robustvla.eval.sweep import SweepConfig, labelled_episode_rows, profile_sweep_defaults
from robustvla.profiles import get_profile

ROBUST_SWEEP_COLUMNS = ("pi0", "RobustVLA")  # Table 1's labels; the first is the control
# the paper's endpoint gains (points) per perturbation: {unified level: RobustVLA - pi0}
PAPER_GAINS = {"action/gaussian": {0.005: 1.3, 0.05: 8.7}, "observation/gaussian": {0.039: 1.9, 0.35: 74.7}}
ROBUST_SWEEP_EPISODE_COLUMNS = ("policy", "spec", "checkpoint", "suite", "task", "perturbation", "level", "index", "init_state", "seed", "outcome", "success", "length", "failure_reason", *COST_EPISODE_COLUMNS)  # the last: when and where each was computed (robustvla.eval.costs)


def robust_sweep_perturbations(levels: dict[str, tuple[float, ...]]) -> list[str]:
    """The sweep's perturbation specs: clean, then every ``name@level``.

    >>> robust_sweep_perturbations({"action/gaussian": (0.005, 0.05)})
    ['clean', 'action/gaussian@0.005', 'action/gaussian@0.05']
    """
    return ["clean", *(f"{name}@{level:g}" for name, grid in levels.items() for level in grid)]


def robust_sweep_config(profile, policies: list[str], levels: dict | None = None, episodes: int | None = None, workers: int | None = None) -> SweepConfig:
    """Every policy on clean and on each perturbation at each of its ``levels`` (default the
    profile's ``robust_sweep_levels``), ``episodes`` (default ``robust_sweep_episodes``) paired
    episodes per (task, level)."""
    prof = get_profile(profile)
    levels = dict(levels or prof.robust_sweep_levels)
    for name, grid in levels.items():
        if len(grid) < 1:
            raise ValueError(f"no levels for {name!r}; give at least one, e.g. {{{name!r}: [0.01, 0.05]}}")
    return SweepConfig.from_dict({
        **profile_sweep_defaults(prof), "policies": list(policies), "perturbations": robust_sweep_perturbations(levels),
        "episodes": episodes or prof.robust_sweep_episodes, "workers": workers or prof.workers, "record_episodes": 0,
    })


def _name_and_level(spec: str) -> tuple[str, float]:
    if spec == "clean":
        return "clean", 0.0
    name, _, level = spec.partition("@")
    return name, float(level) if level else float("nan")


DECODE_COLUMNS = ("queries", "decode_failed", "decode_relaxed")  # a token head's counters (robustvla.eval.sweep.labelled_episode_rows)


def robust_sweep_rows(root, cfg: SweepConfig, labels: dict[str, str]) -> pd.DataFrame:
    """One row per stored episode of the sweep (:data:`ROBUST_SWEEP_EPISODE_COLUMNS`, then
    :data:`DECODE_COLUMNS` when a token head's episodes carry them): ``policy`` is the label,
    ``perturbation`` the name (``clean`` at level 0)."""
    rows = labelled_episode_rows(root, cfg, labels)
    names, levels = zip(*map(_name_and_level, rows.perturbation)) if len(rows) else ((), ())
    decode = list(DECODE_COLUMNS) if rows.decode_failed.notna().any() else []
    return rows.assign(perturbation=list(names), level=list(levels))[[*ROBUST_SWEEP_EPISODE_COLUMNS, *decode]]


def _with_clean(eps: pd.DataFrame, perturbation: str) -> pd.DataFrame:
    """The finished episodes of ``perturbation`` plus the clean ones as its level 0."""
    eps = eps[eps.outcome != "error"]
    return pd.concat([eps[eps.perturbation == "clean"].assign(perturbation=perturbation, level=0.0), eps[eps.perturbation == perturbation]])


def _pairs(eps: pd.DataFrame, control: str, treated: str) -> pd.DataFrame:
    key = ["task", "level", "index"]
    return eps[eps.policy == control][key + ["success"]].merge(eps[eps.policy == treated][key + ["success"]], on=key, suffixes=("_control", "_treated"))


def paired_gains(eps: pd.DataFrame, control: str = ROBUST_SWEEP_COLUMNS[0], treated: str = ROBUST_SWEEP_COLUMNS[1], paper: dict | None = PAPER_GAINS) -> pd.DataFrame:
    """Per (perturbation, level), level 0 being clean: the paired episodes both finished, each
    policy's rate with its Wilson 95% interval (tasks pooled), ``treated - control`` in points
    with Newcombe's 95% interval, the exact McNemar p, and the paper's gain where ``paper``
    ({perturbation: {level: points}}, default RobustVLA's over pi0) gives one."""
    rows = []
    for name in [p for p in dict.fromkeys(eps.perturbation) if p != "clean"]:
        pairs = _pairs(_with_clean(eps, name), control, treated)
        for level, grp in pairs.groupby("level"):
            a, b = grp.success_control.to_numpy(bool), grp.success_treated.to_numpy(bool)
            diff = paired_proportion_difference(a, b)
            row = {"perturbation": name, "level": level, "pairs": len(grp)}
            for who, x in (("control", a), ("treated", b)):
                lo, hi = wilson_interval(int(x.sum()), len(x))
                row.update({f"{who}_rate": x.mean(), f"{who}_low": lo, f"{who}_high": hi})
            row.update(gain=diff["diff"], gain_low=diff["ci_low"], gain_high=diff["ci_high"], mcnemar_p=mcnemar_exact(a, b)["p_value"],
                       paper_gain=(paper or {}).get(name, {}).get(level, np.nan) / 100)
            rows.append(row)
    return pd.DataFrame(rows)


def _design(pairs: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(outcomes, design matrix [1, robust, level, robust x level, task dummies]) of the stacked
    episodes of ``pairs`` (one row per policy per pair)."""
    n = len(pairs)
    level = np.tile(pairs.level.to_numpy(float), 2)
    robust = np.repeat([0.0, 1.0], n)
    y = np.concatenate([pairs.success_control.to_numpy(float), pairs.success_treated.to_numpy(float)])
    tasks = np.tile(pairs.task.to_numpy(), 2)
    dummies = [(tasks == t).astype(float) for t in sorted(set(tasks))[1:]]
    x = np.column_stack([np.ones(2 * n), robust, level, robust * level, *dummies])
    return y, x


def _fit_interaction(y: np.ndarray, x: np.ndarray) -> dict:
    """The logistic model's interaction coefficient (log-odds per unit of level) and the
    likelihood-ratio p of the model with it against the model without it; NaNs (with the
    reason) when the data cannot identify it.

    The likelihood ratio, not a Wald test: when a policy succeeds (or fails) at every episode of
    a level, the coefficient runs off and its standard error with it, but the likelihood stays
    finite and the test stays valid. It treats episodes as independent given policy, level and
    task; for this within-pair contrast that is
    conservative when the two episodes of a pair correlate positively."""
    import warnings

    import statsmodels.api as sm
    from scipy.stats import chi2

    if np.all(y == y[0]):
        return {"coef": np.nan, "p_value": np.nan, "note": "every episode has the same outcome"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # perfect prediction and convergence warnings: the likelihood is still right
        try:
            full = sm.GLM(y, x, family=sm.families.Binomial()).fit()
            reduced = sm.GLM(y, np.delete(x, 3, axis=1), family=sm.families.Binomial()).fit()
        except (np.linalg.LinAlgError, ValueError) as err:
            return {"coef": np.nan, "p_value": np.nan, "note": f"the fit failed: {err}"}
    stat = max(0.0, 2 * (full.llf - reduced.llf))
    return {"coef": float(full.params[3]), "p_value": float(chi2.sf(stat, 1)), "note": ""}


def interaction_test(eps: pd.DataFrame, perturbation: str, control: str = ROBUST_SWEEP_COLUMNS[0], treated: str = ROBUST_SWEEP_COLUMNS[1]) -> dict:
    """Does the gain of ``treated`` over ``control`` grow with the level of ``perturbation``
    (clean as level 0)? The episode-level logistic model of the module docstring: ``coef`` is
    b3 (log-odds per unit of level) and ``p_value`` its likelihood-ratio p, on ``pairs`` paired
    episodes over ``levels`` levels.

    >>> rng = np.random.default_rng(0)
    >>> lv = np.repeat([0.0, 0.5, 1.0], 300)
    >>> eps = pd.concat([pd.DataFrame({"policy": who, "task": 0, "perturbation": "action/gaussian", "level": lv, "index": np.tile(np.arange(300), 3),
    ...     "outcome": "done", "success": rng.random(900) < (0.8 - (0.6 if who == "pi0" else 0.1) * lv)}) for who in ("pi0", "RobustVLA")])
    >>> r = interaction_test(eps, "action/gaussian"); (r["coef"] > 0, r["p_value"] < 0.001, r["pairs"])
    (True, True, 900)
    """
    pairs = _pairs(_with_clean(eps, perturbation), control, treated)
    out = {"perturbation": perturbation, "pairs": len(pairs), "levels": int(pairs.level.nunique())}
    if out["levels"] < 2:
        return {**out, "coef": np.nan, "p_value": np.nan, "note": "fewer than two levels"}
    return {**out, **_fit_interaction(*_design(pairs))}


def paper_gain_curve(perturbation: str, levels) -> np.ndarray:
    """The paper's gain (a fraction) at ``levels``: the straight line through its two endpoint
    gains (:data:`PAPER_GAINS`), extended beyond them and floored at 0.

    >>> paper_gain_curve("action/gaussian", [0.005, 0.05, 0.0275]).round(4).tolist()
    [0.013, 0.087, 0.05]
    """
    if perturbation not in PAPER_GAINS:
        raise ValueError(f"no paper gains for {perturbation!r}; known: {', '.join(PAPER_GAINS)}")
    (l0, g0), (l1, g1) = sorted(PAPER_GAINS[perturbation].items())
    levels = np.asarray(levels, float)
    return np.maximum(0.0, (g0 + (g1 - g0) * (levels - l0) / (l1 - l0)) / 100)


def interaction_power(control_rates: dict[float, float], gains: dict[float, float], pairs_per_level: int, sims: int = 300, alpha: float = 0.05, seed: int = 0) -> dict:
    """The chance that :func:`interaction_test` finds b3 > 0 at two-sided ``alpha`` with
    ``pairs_per_level`` pairs at each level, when the control succeeds at ``control_rates[level]``
    and the treated policy at that plus ``gains[level]`` (clipped to [0, 1]), each episode drawn
    independently (one task). Returns the power, its Monte-Carlo standard error and ``sims``.

    >>> r = interaction_power({0.0: 0.8, 1.0: 0.2}, {0.0: 0.0, 1.0: 0.5}, 200, sims=40)
    >>> r["power"] > 0.9, r["sims"]
    (True, 40)
    """
    rng = np.random.default_rng(seed)
    levels = sorted(control_rates)
    lv = np.repeat(levels, pairs_per_level)
    p0 = np.repeat([control_rates[l] for l in levels], pairs_per_level)
    p1 = np.clip(p0 + np.repeat([gains[l] for l in levels], pairs_per_level), 0.0, 1.0)
    base = pd.DataFrame({"task": 0, "level": lv, "index": np.tile(np.arange(pairs_per_level), len(levels))})
    hits = 0
    for _ in range(sims):
        pairs = base.assign(success_control=rng.random(len(lv)) < p0, success_treated=rng.random(len(lv)) < p1)
        r = _fit_interaction(*_design(pairs))
        hits += bool(np.isfinite(r["p_value"]) and r["p_value"] < alpha and r["coef"] > 0)
    power = hits / sims
    return {"power": power, "se": float(np.sqrt(power * (1 - power) / sims)), "sims": sims}


def robust_sweep_tests(eps: pd.DataFrame, control: str = ROBUST_SWEEP_COLUMNS[0], treated: str = ROBUST_SWEEP_COLUMNS[1], sims: int = 300) -> pd.DataFrame:
    """Per perturbation: :func:`interaction_test`, and the power of this design (the measured
    control rate per level, the paper's gain curve, the smallest pair count of a level)."""
    gains = paired_gains(eps, control, treated)
    rows = []
    for name in dict.fromkeys(gains.perturbation):
        g = gains[gains.perturbation == name]
        row = interaction_test(eps, name, control, treated)
        if name in PAPER_GAINS and len(g) >= 2:
            rates = dict(zip(g.level, g.control_rate))
            power = interaction_power(rates, dict(zip(g.level, paper_gain_curve(name, g.level))), int(g.pairs.min()), sims=sims)
            row.update(power=power["power"], power_se=power["se"], power_pairs_per_level=int(g.pairs.min()))
        rows.append(row)
    return pd.DataFrame(rows)


def trend_verdict(test, widens: str, narrows: str) -> str:
    """The reading of one :func:`interaction_test` row (a ``power`` column, when present, flags a
    thin design): ``widens`` / ``narrows`` name the contrast's growth and shrinkage with the level;
    the paper claims growth."""
    if not np.isfinite(test.p_value):
        return f"not testable: {test.note}"
    if test.p_value < 0.05:
        return f"{widens} with the level, as in the paper" if test.coef > 0 else f"{narrows} with the level: against the paper"
    thin = np.isfinite(getattr(test, "power", np.nan)) and test.power < 0.8
    return f"no trend these {test.pairs} pairs can tell from zero" + (" (a thin design: power under 80%)" if thin else "")


def robust_sweep_markdown(gains: pd.DataFrame, tests: pd.DataFrame, profile, command: str, machine: str, control: str = ROBUST_SWEEP_COLUMNS[0], treated: str = ROBUST_SWEEP_COLUMNS[1]) -> str:
    """The report: per level the two rates and the paired gain, then the trend test and its power."""
    prof = get_profile(profile)
    lines = [
        f"# {control} against {treated} under varying noise level (paper appendix, fig:noise_level_robustness)", "",
        f"Profile `{prof.name}`: {prof.suite} tasks {list(prof.tasks)}; level = share of the modality's largest allowed value "
        "(action sigma = 2 x level, image sigma = 255 x level); level 0 is the clean cell. Episode i of a (task, level) has the same init state "
        "and seed for both policies (paired); errored episodes are left out of both.", "",
        f"Made by `{command}` on {machine}.", "",
        f"| perturbation | level | pairs | {control} [95% CI] | {treated} [95% CI] | gain, points [95% CI] | McNemar p | paper's gain |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in gains.itertuples():
        paper = f"{100 * r.paper_gain:+.1f}" if np.isfinite(r.paper_gain) else ""
        lines.append(f"| {r.perturbation} | {100 * r.level:g}% | {r.pairs} | {100 * r.control_rate:.0f}% [{100 * r.control_low:.0f}, {100 * r.control_high:.0f}] | "
                     f"{100 * r.treated_rate:.0f}% [{100 * r.treated_low:.0f}, {100 * r.treated_high:.0f}] | {100 * r.gain:+.1f} [{100 * r.gain_low:+.0f}, {100 * r.gain_high:+.0f}] | {r.mcnemar_p:.3g} | {paper} |")
    lines += ["", "## Does the gain grow with the level?", "",
              "Episode-level logistic model `success ~ robust + level + robust x level + task`, the interaction tested by the likelihood ratio "
              "(valid when a policy succeeds at every episode of a level; episodes taken as independent, which is conservative for this within-pair contrast); "
              "the paper's claim is a positive `robust x level` coefficient (log-odds per unit of level). The power is the chance that this design "
              "finds it at p < 0.05 if the true gain follows the paper's line through its two endpoint gains, with the measured control rates "
              "(simulated, independent episodes).", "",
              "| perturbation | pairs | levels | robust x level | p | power for the paper's effect | verdict |", "|---|---|---|---|---|---|---|"]
    for r in tests.itertuples():
        power = f"{100 * r.power:.0f}% (+-{100 * r.power_se:.0f}, {r.power_pairs_per_level} pairs per level)" if np.isfinite(getattr(r, "power", np.nan)) else "n/a"
        lines.append(f"| {r.perturbation} | {r.pairs} | {r.levels} | {r.coef:+.2f} | {r.p_value:.3g} | {power} | {trend_verdict(r, 'the gain grows', 'the gain shrinks')} |")
    return "\n".join(lines) + "\n"


__all__ = ["DECODE_COLUMNS", "PAPER_GAINS", "ROBUST_SWEEP_COLUMNS", "ROBUST_SWEEP_EPISODE_COLUMNS", "interaction_power", "interaction_test", "paired_gains", "paper_gain_curve",
           "robust_sweep_config", "robust_sweep_markdown", "robust_sweep_perturbations", "robust_sweep_rows", "robust_sweep_tests", "trend_verdict"]
