"""Table 1's numbers from one row per episode: every column's rates and the paired tests.

The input is the committed episode table (``reports/<profile>/table1_episodes.csv``, one row per
episode: ``policy`` is the column label, with ``suite``, ``task``, ``perturbation``, ``index``
and ``outcome``), so every figure of the report can be recomputed from that file alone:

- rows (:func:`table1_rows`): clean, each of the 17 perturbations, each modality's average, the
  *unseen* perturbations (the input perturbations that are not training arms: external force,
  irrelevant objects, lighting) and all 17 pooled; clean is left out of every average, as in the
  paper. An average row pools every episode of its perturbations (equal episodes per row and
  task, so this is the mean of the rows);
- rates (:func:`column_rates`): each column's success rate over its own finished episodes with a
  Wilson 95% interval; errored episodes never count and are reported apart (``errors``);
- paired comparisons (:func:`paired_comparisons`): column ``b`` against column ``a`` on the
  episodes both finished (same suite, task, perturbation and episode index, which fixes the
  init state and the episode seed): a column with fewer episodes pairs on the common indices.
  Each gives the difference ``b - a`` with Newcombe's interval for paired proportions and the
  exact McNemar test;
- :func:`table1_statistics`: every method's column against the control per row and pooled
  (Holm's correction over all these per-row tests; the uncorrected per-row p-values are
  exploratory), the robust column against every other method's column pooled, and each seeded
  method's second training seed against its first (the seed spread; second-seed columns enter
  no other comparison).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from robustvla import perturbations as P
from robustvla.eval.stats import holm, mcnemar_exact, paired_proportion_difference, wilson_interval

UNSEEN = ("environment/external_force", "environment/irrelevant_objects", "environment/lighting")  # input perturbations that are no training arm
UNSEEN_ROW = "unseen (force, objects, lighting)"
PAIR_KEY = ["suite", "task", "perturbation", "index"]  # fixes the init state and the episode seed
COMPARISON_COLUMNS = ["a", "b", "row", "kind", "pairs", "a_rate", "b_rate", "diff", "low", "high", "a_only", "b_only", "p"]
ROW_KINDS = ("row", "average", "unseen", "all")  # a single perturbation (or clean), a modality average, the unseen group, all perturbations


def table1_rows(perturbations) -> list[tuple[str, str, tuple[str, ...]]]:
    """(row label, kind, perturbations pooled) for the perturbations present: clean and the
    registry's perturbations in the paper's order, then the averages of :data:`ROW_KINDS`."""
    present = set(perturbations)
    single = [p for p in ["clean", *P.names()] if p in present]
    unknown = sorted(present - set(single))
    if unknown:
        raise ValueError(f"unknown perturbations in the episode table: {unknown}; valid: clean, {', '.join(P.names())}")
    rows = [(p, "row", (p,)) for p in single]
    perturbed = [p for p in single if p != "clean"]
    for m in P.MODALITIES:
        group = tuple(p for p in perturbed if p.split("/")[0] == m)
        if group:
            rows.append((f"average {m}", "average", group))
    unseen = tuple(p for p in perturbed if p in UNSEEN)
    if unseen:
        rows.append((UNSEEN_ROW, "unseen", unseen))
    if perturbed:
        rows.append((f"all {len(perturbed)} perturbations", "all", tuple(perturbed)))
    return rows


def _check_episodes(eps: pd.DataFrame) -> None:
    missing = sorted({"policy", *PAIR_KEY, "outcome"} - set(eps.columns))
    if missing:
        raise ValueError(f"the episode table lacks columns {missing}")
    bad = sorted(set(eps.outcome) - {"success", "failure", "error"})
    if bad:
        raise ValueError(f"unknown episode outcomes {bad}; valid: success, failure, error")


def column_rates(eps: pd.DataFrame, columns: list[str]) -> pd.DataFrame:
    """One row per (table row, column): ``episodes`` finished, ``successes``, ``rate`` with its
    Wilson 95% interval (``low``, ``high``) and ``errors`` (left out of the rate). A column
    with no episode gets NaN rates."""
    _check_episodes(eps)
    out = []
    for label, kind, group in table1_rows(eps.perturbation.unique()):
        in_row = eps[eps.perturbation.isin(group)]
        for col in columns:
            mine = in_row[in_row.policy == col]
            done = mine[mine.outcome != "error"]
            n, k = len(done), int((done.outcome == "success").sum())
            lo, hi = wilson_interval(k, n) if n else (float("nan"), float("nan"))
            out.append({"row": label, "kind": kind, "policy": col, "episodes": n, "successes": k, "rate": k / n if n else float("nan"),
                        "low": lo, "high": hi, "errors": int((mine.outcome == "error").sum())})
    return pd.DataFrame(out)


def _paired(eps: pd.DataFrame, a: str, b: str) -> pd.DataFrame:
    """The episodes both columns finished, side by side (``a``, ``b``: success)."""
    done = eps[eps.outcome != "error"]
    left = done[done.policy == a][PAIR_KEY + ["outcome"]].rename(columns={"outcome": "a"})
    right = done[done.policy == b][PAIR_KEY + ["outcome"]].rename(columns={"outcome": "b"})
    pairs = left.merge(right, on=PAIR_KEY, how="inner")
    pairs["a"], pairs["b"] = pairs.a == "success", pairs.b == "success"
    return pairs


def paired_comparisons(eps: pd.DataFrame, comparisons: list[tuple[str, str]], kinds: tuple[str, ...] = ROW_KINDS) -> pd.DataFrame:
    """One row per (comparison ``(a, b)``, table row of ``kinds``): ``pairs`` (episodes both
    finished), each side's rate on them, ``diff`` = b - a with Newcombe's 95% interval
    (``low``, ``high``), the discordant counts and the exact McNemar ``p``. Comparisons with no
    common episode give NaNs."""
    _check_episodes(eps)
    rows = [r for r in table1_rows(eps.perturbation.unique()) if r[1] in kinds]
    out = []
    for a, b in comparisons:
        pairs = _paired(eps, a, b)
        for label, kind, group in rows:
            sel = pairs[pairs.perturbation.isin(group)]
            d = paired_proportion_difference(sel.a.to_numpy(), sel.b.to_numpy())
            test = mcnemar_exact(sel.a.to_numpy(), sel.b.to_numpy()) if len(sel) else {"a_only": 0, "b_only": 0, "p_value": float("nan")}
            out.append({"a": a, "b": b, "row": label, "kind": kind, "pairs": d["n"],
                        "a_rate": float(sel.a.mean()) if len(sel) else float("nan"), "b_rate": float(sel.b.mean()) if len(sel) else float("nan"),
                        "diff": d["diff"], "low": d["ci_low"], "high": d["ci_high"], "a_only": test["a_only"], "b_only": test["b_only"], "p": test["p_value"]})
    return pd.DataFrame(out, columns=COMPARISON_COLUMNS)


@dataclass
class Table1Statistics:
    """Everything the Table 1 report states, computed from the episode table (see the module)."""

    columns: list[str]  # the evaluated columns, in the table's order
    control: str
    robust: str | None
    rates: pd.DataFrame  # column_rates
    versus_control: pd.DataFrame  # paired_comparisons (control, column) of every first-seed column, every row; p_holm on kind == "row"
    versus_robust: pd.DataFrame  # paired_comparisons (column, robust) of every first-seed column but the control, pooled rows only
    seeds: pd.DataFrame  # paired_comparisons (first seed, second seed) of each seeded method, pooled rows only

    def seed_spread(self) -> float:
        """The largest |seed-to-seed difference| over all perturbations (NaN without a second seed)."""
        pooled = self.seeds[self.seeds.kind == "all"]
        return float(pooled["diff"].abs().max()) if len(pooled) else float("nan")


def table1_statistics(eps: pd.DataFrame, columns: list[str], control: str, robust: str | None = None, seed_pairs: dict[str, str] | None = None) -> Table1Statistics:
    """:class:`Table1Statistics` of the columns ``columns`` (labels in ``eps.policy``) of one
    episode table: ``control`` is the reference column (pi0), ``robust`` the method compared with
    every other column, ``seed_pairs`` maps a first-seed column to its second-seed column."""
    if control not in columns:
        raise ValueError(f"the control column {control!r} is not among the columns {columns}")
    second = set((seed_pairs or {}).values())  # second-seed columns: compared with their first seed only
    others = [c for c in columns if c != control and c not in second]
    vs_control = paired_comparisons(eps, [(control, c) for c in others])
    per_row = vs_control.kind == "row"
    vs_control["p_holm"] = np.nan
    vs_control.loc[per_row, "p_holm"] = holm(vs_control.loc[per_row, "p"].to_numpy())
    pooled = ("average", "unseen", "all")
    vs_robust = paired_comparisons(eps, [(c, robust) for c in others if c != robust] if robust in columns else [], pooled)
    seeds = paired_comparisons(eps, [(a, b) for a, b in (seed_pairs or {}).items() if a in set(eps.policy) and b in set(eps.policy)], pooled)
    return Table1Statistics(list(columns), control, robust if robust in columns else None, column_rates(eps, columns), vs_control, vs_robust, seeds)


__all__ = ["PAIR_KEY", "ROW_KINDS", "Table1Statistics", "UNSEEN", "UNSEEN_ROW", "column_rates", "paired_comparisons", "table1_rows", "table1_statistics"]
