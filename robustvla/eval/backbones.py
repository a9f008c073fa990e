"""Three backbones under the 17 perturbations (Fig. 3c), pi0 against pi0-FAST over noise levels
(appendix ``fig:robust_test_step``), and OpenVLA-style with BYOVLA and RobustVLA (Table 7).

Each backbone is its own baseline (the profile's demos, clean budget and augmentation: pi0's
``train_steps`` at ``batch_size``), fine-tuned under Table 1's protocol with the clean objective
(its control, training seed 0); pi0's is Table 1's own control, the one pi0 every notebook uses. So
all three saw the same data for the same number of steps, and none is tuned more than the others.

A backbone whose clean success is below :data:`COMPARABLE_CLEAN` is reported as not comparable, and
its robustness is also read as the drop from its own clean rate.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from robustvla.eval.robust_sweep import interaction_test, robust_sweep_config, trend_verdict
from robustvla.eval.stats import COMPARABLE_CLEAN, wilson_interval
from robustvla.eval.sweep import SweepConfig, expand_perturbations, labelled_episode_rows
from robustvla.perturbations import MODALITIES
from robustvla.profiles import get_profile

BACKBONES = {"pi0": "pi0", "pi0-FAST": "pi0_fast", "OpenVLA-style": "openvla"}  # label -> policy type (robustvla.policies.POLICIES)
OPENVLA_COLUMNS = ("OpenVLA-style", "BYOVLA(OpenVLA-style)", "RobustVLA(OpenVLA-style)")
BYOVLA_ROWS_MODALITIES = ("observation", "environment")  # BYOVLA edits images: on this backbone only clean and these rows


def backbone_policies(profile, labels=tuple(BACKBONES), progress: bool = True) -> dict[str, str]:
    """{label: policy spec} of each backbone's clean control (its baseline fine-tuned under
    Table 1's protocol with the clean objective, seed ``table1_seeds[0]``), trained when missing."""
    from robustvla import pipeline

    prof = get_profile(profile)
    unknown = [lab for lab in labels if lab not in BACKBONES]
    if unknown:
        raise ValueError(f"unknown backbones {unknown}; valid: {', '.join(BACKBONES)}")
    out = {}
    for label in labels:
        kind = BACKBONES[label]
        backbone = None if kind == prof.policy else kind  # pi0: Table 1's own control
        out[label] = pipeline.finetuned_policy(prof, "baseline", progress=progress, seed=prof.table1_seeds[0], backbone=backbone)
    return out


def openvla_policies(profile, progress: bool = True) -> dict[str, str]:
    """Table 7's columns: OpenVLA-style's control, BYOVLA around it, RobustVLA fine-tuned from its baseline."""
    from robustvla import pipeline
    from robustvla.eval.harness import BYOVLA_PREFIX

    prof = get_profile(profile)
    seed = prof.table1_seeds[0]
    control = pipeline.finetuned_policy(prof, "baseline", progress=progress, seed=seed, backbone="openvla")
    robust = pipeline.finetuned_policy(prof, "robustvla", progress=progress, seed=seed, backbone="openvla")
    return dict(zip(OPENVLA_COLUMNS, (control, BYOVLA_PREFIX + control, robust)))


def backbones_config(profile, policies: list[str], episodes: int | None = None, workers: int | None = None, perturbations=None) -> SweepConfig:
    """The profile's backbone rows (``backbone_perturbations``; cpu: Table 1's, clean + the 17 at
    their defaults; or ``perturbations``) at ``episodes`` (default the profile's
    ``backbone_episodes``) per (task, row): pi0's cells are the first episodes of Table 1's."""
    from robustvla.eval.table1 import table1_config

    prof = get_profile(profile)
    cfg = table1_config(prof, policies, episodes=episodes or prof.backbone_episodes, workers=workers)
    cfg.perturbations = list(prof.backbone_perturbations if perturbations is None else perturbations)
    return cfg


def byovla_rows(profile=None) -> list[str]:
    """Clean and the rows BYOVLA can reach on an OpenVLA-style backbone (the visual ones); with
    ``profile``, those among its backbone rows (``backbone_perturbations``)."""
    from robustvla import perturbations as P

    rows = ["clean", *(n for m in BYOVLA_ROWS_MODALITIES for n in P.names(m))]
    if profile is None:
        return rows
    among = set(expand_perturbations(list(get_profile(profile).backbone_perturbations), None))
    return [r for r in rows if r in among]


def fast_sweep_config(profile, policies: list[str], episodes: int | None = None, workers: int | None = None) -> SweepConfig:
    """The appendix comparison: action and observation Gaussian noise on ``02_noise_sweep``'s level
    grid (the profile's ``levels``), ``episodes`` (default ``backbone_episodes``) per (task, level)."""
    prof = get_profile(profile)
    levels = {"action/gaussian": tuple(prof.levels), "observation/gaussian": tuple(prof.levels)}
    return robust_sweep_config(prof, policies, levels=levels, episodes=episodes or prof.backbone_episodes, workers=workers)


def backbone_rows(root, cfg: SweepConfig, labels: dict[str, str]) -> pd.DataFrame:
    """One row per stored episode (:func:`robustvla.eval.sweep.labelled_episode_rows`)."""
    return labelled_episode_rows(root, cfg, labels)


def backbone_summary(eps: pd.DataFrame) -> pd.DataFrame:
    """Per backbone: clean success with its Wilson interval, whether it is comparable (clean >=
    :data:`COMPARABLE_CLEAN`), and per modality the pooled success, its interval and the drop
    from the backbone's own clean rate (points)."""
    eps = eps[eps.outcome != "error"]
    rows = []
    for policy in dict.fromkeys(eps.policy):
        mine = eps[eps.policy == policy]
        clean = mine[mine.perturbation == "clean"].success
        lo, hi = wilson_interval(int(clean.sum()), len(clean))
        row = {"policy": policy, "clean_episodes": len(clean), "clean": clean.mean() if len(clean) else np.nan, "clean_low": lo, "clean_high": hi}
        row["comparable"] = bool(row["clean"] >= COMPARABLE_CLEAN) if len(clean) else False
        modality = mine.perturbation.str.split("/").str[0]
        for m in MODALITIES:
            grp = mine[(modality == m) & (mine.perturbation != "clean")].success
            lo, hi = wilson_interval(int(grp.sum()), len(grp))
            rate = grp.mean() if len(grp) else np.nan
            row.update({f"{m}": rate, f"{m}_low": lo, f"{m}_high": hi, f"{m}_drop": rate - row["clean"], f"{m}_episodes": len(grp)})
        rows.append(row)
    return pd.DataFrame(rows)


def decode_counts(eps: pd.DataFrame) -> pd.DataFrame:
    """Per cell (policy, task, perturbation) of a token head: its episodes, queries, and the
    queries whose action tokens did not decode (``decode_failed``: zero actions were executed,
    the episode is scored as it went) or decoded with a wrong coefficient count
    (``decode_relaxed``). Policies without the counters (pi0) have no rows."""
    cols = ["policy", "task", "perturbation", "episodes", "queries", "decode_failed", "decode_relaxed"]
    if "decode_failed" not in eps:
        return pd.DataFrame(columns=cols)
    mine = eps[(eps.outcome != "error") & eps.decode_failed.notna()]
    if mine.empty:
        return pd.DataFrame(columns=cols)
    if "level" in mine:  # a level sweep's rows (robust_sweep_rows): a cell is its name at its level
        level = mine.level.fillna(0.0)
        mine = mine.assign(perturbation=[f"{name}@{lv:g}" if lv > 0 else name for name, lv in zip(mine.perturbation, level)])
    out = mine.groupby(["policy", "task", "perturbation"], sort=False).agg(episodes=("index", "size"), queries=("queries", "sum"), decode_failed=("decode_failed", "sum"),
                                                                      decode_relaxed=("decode_relaxed", "sum")).reset_index()
    return out.astype({k: int for k in ("episodes", "queries", "decode_failed", "decode_relaxed")})[cols]


def decode_markdown(counts: pd.DataFrame) -> list[str]:
    """The report's section on undecodable action sequences: per token head the totals (failed and
    relaxed decodes), then every cell with a failed decode; relaxed decodes per cell stay in the
    episode CSVs."""
    if counts.empty:
        return []
    lines = ["", "## Undecodable action sequences (token heads)", "",
             "A query whose tokens do not decode executes the all-zero chunk in the normalised action space (lerobot's choice for pi0-FAST) "
             "and the episode is scored as it went; "
             "a relaxed decode had the wrong number of coefficients (zero-padded or cut).", "",
             "| backbone | cells | queries | failed decodes | relaxed decodes |", "|---|---|---|---|---|"]
    for policy, g in counts.groupby("policy", sort=False):
        q = int(g.queries.sum())
        lines.append(f"| {policy} | {len(g)} | {q:,} | {int(g.decode_failed.sum()):,} ({100 * g.decode_failed.sum() / max(q, 1):.1f}%) | "
                     f"{int(g.decode_relaxed.sum()):,} ({100 * g.decode_relaxed.sum() / max(q, 1):.1f}%) |")
    bad = counts[counts.decode_failed > 0]
    if bad.empty:
        lines += ["", f"No cell had a failed decode ({len(counts)} cells)."]
    else:
        lines += ["", f"Cells with a failed decode ({len(bad)} of {len(counts)}; every other cell had none):", "",
                  "| backbone | task | row | episodes | queries | failed | relaxed |", "|---|---|---|---|---|---|---|"]
        lines += [f"| {r.policy} | {r.task} | {r.perturbation} | {r.episodes} | {r.queries:,} | {r.decode_failed:,} | {r.decode_relaxed:,} |" for r in bad.itertuples()]
    return lines


def fast_trend_tests(sweep: pd.DataFrame) -> pd.DataFrame:
    """Per perturbation of the level sweep: does pi0's lead over pi0-FAST grow with the level?
    :func:`robustvla.eval.robust_sweep.interaction_test` with pi0-FAST as the control and pi0 as
    the treated policy (``coef`` > 0: the gap widens, as the paper's appendix finds)."""
    names = [p for p in dict.fromkeys(sweep.perturbation) if p != "clean"]
    return pd.DataFrame([interaction_test(sweep, name, control="pi0-FAST", treated="pi0") for name in names])


def backbones_markdown(summary: pd.DataFrame, versus: dict[str, pd.DataFrame], fast_gains: pd.DataFrame | None, speed: dict | None, made: dict,
                       decodes: pd.DataFrame | None = None, fast_trend: pd.DataFrame | None = None) -> str:
    """The report: clean success and comparability, per-modality success and drop, each backbone
    against pi0 per modality (paired, McNemar), the noise-level gap and whether it widens
    (``fast_trend``: :func:`fast_trend_tests`), the inference cost, and the token heads'
    undecodable sequences per cell (``decodes``: :func:`decode_counts`)."""
    from robustvla.eval.versus import modality_verdicts

    lines = ["# Three backbones (paper Fig. 3c; appendix fig:robust_test_step)", "",
             f"Profile `{made.get('profile', '?')}`; each backbone is its own baseline on the same demos with the same budget, fine-tuned under Table 1's protocol "
             "with the clean objective (seed 0); pi0 is Table 1's control. Made by " f"`{made.get('command', '?')}` on {made.get('machine', '?')}.", "",
             "| backbone | clean [95% CI] | comparable | " + " | ".join(f"{m} [95% CI] (drop from clean)" for m in MODALITIES) + " |",
             "|---|---|---|" + "---|" * len(MODALITIES)]
    for r in summary.to_dict("records"):
        cells = [f"{100 * r[m]:.0f}% [{100 * r[f'{m}_low']:.0f}, {100 * r[f'{m}_high']:.0f}] ({100 * r[f'{m}_drop']:+.0f})" if r[f"{m}_episodes"] else "-" for m in MODALITIES]
        lines.append(f"| {r['policy']} | {100 * r['clean']:.0f}% [{100 * r['clean_low']:.0f}, {100 * r['clean_high']:.0f}] | "
                     f"{'yes' if r['comparable'] else f'**no** (clean below {100 * COMPARABLE_CLEAN:.0f}%)'} | " + " | ".join(cells) + " |")
    bad = summary[~summary.comparable]
    if len(bad):
        lines += ["", f"Not comparable: {', '.join(bad.policy)} (clean success below {100 * COMPARABLE_CLEAN:.0f}%). Its rows above are read as the drop from its own clean rate, "
                  "not against pi0's rates."]
    for label, table in versus.items():
        v = modality_verdicts(table)
        lines += ["", f"## {label} against pi0, paired per modality", "", f"| modality | pairs | {label} - pi0 | McNemar p | reading |", "|---|---|---|---|---|"]
        lines += [f"| {r.modality} | {r.episodes} | {100 * r.difference:+.1f} pts | {r.mcnemar_p:.3g} | {r.verdict.replace('helps', 'better').replace('hurts', 'worse')} |" for r in v.itertuples()]
    if fast_gains is not None and len(fast_gains):
        lines += ["", "## pi0 against pi0-FAST over noise levels (appendix fig:robust_test_step)", "",
                  "The paper: pi0 beats pi0-FAST at nearly every level, and the gap widens with severity.", "",
                  "| perturbation | level | pairs | pi0-FAST | pi0 | pi0 - pi0-FAST, points [95% CI] | McNemar p |", "|---|---|---|---|---|---|---|"]
        for r in fast_gains.itertuples():
            lines.append(f"| {r.perturbation} | {100 * r.level:g}% | {r.pairs} | {100 * r.control_rate:.0f}% | {100 * r.treated_rate:.0f}% | "
                         f"{100 * r.gain:+.1f} [{100 * r.gain_low:+.0f}, {100 * r.gain_high:+.0f}] | {r.mcnemar_p:.3g} |")
    if fast_trend is not None and len(fast_trend):
        lines += ["", "### Does the gap widen with the level?", "",
                  "The episode-level logistic model of `07_robust_sweep` (`success ~ pi0 + level + pi0 x level + task`, clean as level 0, "
                  "the interaction by the likelihood ratio; episodes taken as independent). The paper's claim is a positive `pi0 x level`.", "",
                  "| perturbation | pairs | levels | pi0 x level | p | verdict |", "|---|---|---|---|---|---|"]
        lines += [f"| {r.perturbation} | {r.pairs} | {r.levels} | {r.coef:+.2f} | {r.p_value:.3g} | {trend_verdict(r, 'the gap widens', 'the gap narrows')} |"
                  for r in fast_trend.itertuples()]
    if speed:
        lines += ["", "## Inference cost, measured side by side (one torch thread, the same observations)", "",
                  "| backbone | s/query median [q25, q75] | policy s/episode median |", "|---|---|---|"]
        episodes = speed.get("episodes", {}).get("policy_seconds", {})
        for label, q in speed["query_seconds"].items():
            if label.startswith("BYOVLA"):
                continue
            e = episodes.get(label)
            lines.append(f"| {label} | {q['median']:.4f} [{q['q25']:.4f}, {q['q75']:.4f}] | {e['median']:.2f} |" if e else f"| {label} | {q['median']:.4f} [{q['q25']:.4f}, {q['q75']:.4f}] | - |")
    if decodes is not None:
        lines += decode_markdown(decodes)
    return "\n".join(lines) + "\n"


__all__ = ["BACKBONES", "BYOVLA_ROWS_MODALITIES", "COMPARABLE_CLEAN", "OPENVLA_COLUMNS", "backbone_policies", "backbone_rows", "backbone_summary", "backbones_config",
           "backbones_markdown", "byovla_rows", "decode_counts", "decode_markdown", "fast_sweep_config", "openvla_policies"]
