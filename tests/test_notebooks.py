"""Every notebook runs under papermill at profile=smoke, into a scratch folder."""

from __future__ import annotations

import json

import mlflow
import pandas as pd
import pytest

from robustvla.notebooks import list_notebooks, run_notebook, shared_kernel
from robustvla.profiles import get_profile
from robustvla.track.mlflow_runs import get_local_run
from robustvla.track.rerun_rec import verify_rrd

# slow; and one xdist worker runs them in order: later notebooks use the runs earlier ones made.
# (Two groups on two workers were tried: two notebook kernels at once oversubscribe the two cores,
# since each kernel trains and evaluates with its own threads and workers, and ran slower.)
# 15_libero_long needs nothing the others make (its own suite, demos and runs) and is a group of
# its own, collected after "notebooks": the other worker, free while the notebook worker is the
# long pole, takes it (the FR5 twin's two, as a group of their own, gained nothing: 1,122 s
# against 1,117 s of pytest from a fresh clone).
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("notebooks")]
NOTEBOOKS = list_notebooks()
OWN_GROUP = {"15_libero_long": "libero_long"}  # notebook -> its xdist group beside "notebooks"


def test_notebooks_exist_with_parameters_cell():
    assert NOTEBOOKS, "no notebooks found"
    for nb in NOTEBOOKS:
        cells = json.loads(nb.read_text())["cells"]
        tagged = [c for c in cells if "parameters" in c.get("metadata", {}).get("tags", [])]
        assert len(tagged) == 1 and "profile" in "".join(tagged[0]["source"]), nb.name
        assert json.loads(nb.read_text())["metadata"]["kernelspec"]["name"] == "python3"


def _table_rows(markdown: str) -> list[str]:
    """The data rows of the markdown tables in ``markdown`` (header and separator left out)."""
    lines = [ln for ln in markdown.splitlines() if ln.startswith("|")]
    return [ln for ln in lines if not set(ln) <= set("|-") and not ln.startswith(("| perturbation |", "| # |", "| policy |"))]


def _check_quickstart(out, prof):
    rrds = list(out.glob("quickstart_*.rrd"))
    assert rrds
    verify_rrd(rrds[0])
    assert (out / "quickstart_frames.png").stat().st_size > 1000
    runs = mlflow.search_runs(experiment_names=["robustvla/smoke/quickstart"], output_format="list")
    assert runs and runs[0].info.status == "FINISHED"
    assert runs[0].data.params["profile"] == "smoke" and "length" in runs[0].data.metrics
    arts = [a.path for a in mlflow.MlflowClient().list_artifacts(runs[0].info.run_id, "rerun")]
    assert arts and arts[0].endswith(".rrd")


def _check_perturbations(out, prof):
    for name in ("perturbations_images.png", "perturbations_actions.png", "fig2_perturbations_overview.png"):
        assert (out / name).stat().st_size > 1000, name
    rows = _table_rows((out / "perturbations_instructions.md").read_text())
    assert len(rows) == len(prof.tasks) * 4  # each task's instruction and its 3 instruction perturbations


def _table1_rows(prof) -> list[str]:
    """Table 1's rows at ``prof``: clean and the profile's perturbations."""
    from robustvla.eval.sweep import expand_perturbations

    return expand_perturbations(list(prof.table1_perturbations), None)


def _rebuild(prof, notebook, out):
    """What ``reproduce --from-committed`` does, and the committed data (tables, json) it rests on
    left byte-identical: a rebuild is a fixed point of its data."""
    from robustvla.reports import rebuild_from_committed

    data = {p: p.read_bytes() for p in out.iterdir() if p.suffix in (".csv", ".json")}
    rebuild_from_committed(prof, [notebook], reports_dir=out.parent, log=lambda _: None)
    assert {p: p.read_bytes() for p in data} == data, [p.name for p in data if p.read_bytes() != data[p]]


def _check_noise_sweep(out, prof):
    df = pd.read_csv(out / "fig3a_noise_sweep.csv")
    per_policy = len(prof.tasks) * (1 + len(prof.sweep_perturbations) * len(prof.levels))  # clean + each perturbation at each level
    assert len(df) == 3 * per_policy and set(df.label) == {"pi0", "scripted expert (privileged)", "OpenVLA-style"} and df.policy.nunique() == 3
    assert (df[df.label != "OpenVLA-style"].episodes_done == prof.sweep_episodes).all() and (df[df.label == "OpenVLA-style"].episodes_done == prof.backbone_episodes).all()
    assert (out / "fig3a_noise_sweep.png").stat().st_size > 1000
    eps = pd.read_csv(out / "fig3a_noise_sweep_episodes.csv")
    assert len(eps) == df.episodes_done.sum() and set(eps.policy) == set(df.label) and eps.finished_at.notna().all()
    report = (out / "noise_sweep.md").read_text()
    assert all(f"## {name} (" in report for name in prof.sweep_perturbations) and "## Drop from clean at the strongest level" in report
    assert f"## Cost of this run\n\n- Evaluation: {len(eps):,} new episodes" in report  # a fresh store: every episode is this run's
    _rebuild(prof, "02_noise_sweep", out)
    assert (out / "noise_sweep.md").read_text() == report


def _check_training_dynamics(out, prof):
    """Table 1's fine-tunes, not runs of its own: RobustVLA at every seed and w/o UCB at the first."""
    keys = [f"robustvla_seed{s}" for s in prof.table1_seeds] + [f"no_ucb_seed{prof.table1_seeds[0]}"]
    assert sorted(p.stem.removeprefix("training_dynamics_") for p in out.glob("training_dynamics_*.csv")) == sorted(keys)
    made = json.loads((out / "training_dynamics_run.json").read_text())
    for key in keys:
        h = pd.read_csv(out / f"training_dynamics_{key}.csv", index_col=0)
        assert h.index.max() == prof.finetune_steps and {"clean", "out", "in"} <= set(h.columns), key
        assert get_local_run(made["runs"][key]).data.params["train.init_from"], key  # a fine-tune of the baseline
    report = (out / "training_dynamics.md").read_text()
    assert all(f"| {key} | {made['runs'][key]} | {prof.finetune_steps:,} |" in report for key in keys)
    assert (out / "fig12_training_dynamics.png").stat().st_size > 1000


def _check_table1(out, prof):
    from robustvla.eval.table1 import Table1Run, table1_columns, write_table1_report

    report = (out / "table1.md").read_text()
    rows = _table_rows(report.split("## The table")[1].split("\n## ")[0])
    table_rows = _table1_rows(prof)
    assert len(rows) == len(table_rows) + 4 + 1 + 1 and rows[0].startswith("| clean |") and rows[-2].startswith("| **unseen (force, objects, lighting)** |")
    assert rows[-1].startswith(f"| **all {len(table_rows) - 1} perturbations** |")
    assert f"clean plus {len(table_rows) - 1} of the 17 perturbations (" in report or len(table_rows) == 18
    run = Table1Run.load(out)
    assert [c.label for c in run.columns] == [c.label for c in table1_columns(prof)]  # the seven columns and the second seeds, in the paper's order
    evaluated = [c for c in run.columns if c.evaluated]
    assert {"pi0", "RobustVLA", "w/o UCB", "pi0 (seed 1)"} <= {c.label for c in evaluated}
    for c in run.columns:  # a column the harness cannot build yet (BYOVLA before its wrapper lands) is shown, not dropped
        assert c.evaluated or f"| {c.label} | {c.method} |" in report and c.status.startswith("not yet evaluated")
    eps = pd.read_csv(out / "table1_episodes.csv")
    assert len(eps) == len(table_rows) * len(prof.tasks) * sum(c.episodes for c in evaluated) and set(eps.outcome) <= {"success", "failure", "error"}
    assert set(eps.policy) == {c.label for c in evaluated} and eps.checkpoint.notna().all() and eps.run.notna().all()
    assert "A method difference smaller than the seed spread" in report or "seed spread is unknown" in report
    assert (out / "table1.png").stat().st_size > 1000 and (out / "table1_budget.csv").exists()
    write_table1_report(Table1Run.load(out), out)  # what reproduce --from-committed does
    assert (out / "table1.md").read_text() == report
    # the render check: the control's clean, lighting and irrelevant-objects episodes under both scenes
    from robustvla.eval.render_check import FULL_LABEL, ROWS, TABLE1_LABEL
    from robustvla.reports import rebuild_from_committed

    check = pd.read_csv(out / "table1_render_check_episodes.csv")
    assert set(check.scene) == {TABLE1_LABEL, FULL_LABEL} and set(check.perturbation) == set(ROWS) and len(check) == 2 * len(ROWS) * len(prof.tasks) * prof.table1_episodes
    assert not check[check.scene == FULL_LABEL].fast_visuals.any() and check[check.scene == TABLE1_LABEL].lite.all()
    md = (out / "table1_render_check.md").read_text()
    assert all(f"| {r} |" in md for r in ROWS)
    assert "table1_render_check.md" in [p.name for p in rebuild_from_committed(prof, ["04_table1"], reports_dir=out.parent)["04_table1"]]
    assert (out / "table1_render_check.md").read_text() == md


def _check_mixed(out, prof):
    eps = pd.read_csv(out / "mixed_episodes.csv")
    assert set(eps.policy) == {"pi0", "RobustVLA", "BYOVLA"} and len(eps) == 3 * len(prof.tasks) * prof.mixed_episodes
    from robustvla.perturbations import INPUT_SIDE, OUTPUT_SIDE

    pairs = eps.perturbations.str.split("+")
    assert all(len(p) == 2 and p[0] in INPUT_SIDE and p[1] in OUTPUT_SIDE for p in pairs), eps.perturbations.tolist()  # one input-side, one output-side
    assert (eps.groupby(["task", "index"]).perturbations.nunique() == 1).all()  # the same pair for every policy: paired
    report = (out / "mixed.md").read_text()
    assert "| RobustVLA |" in report and "| BYOVLA |" in report and "paired t-test" in report and "a thin result" in report
    assert (out / "fig4c_mixed.png").stat().st_size > 1000
    _rebuild(prof, "08_mixed", out)  # what reproduce --from-committed does
    assert (out / "mixed.md").read_text() == report


def _check_robust_sweep(out, prof):
    eps = pd.read_csv(out / "robust_sweep_episodes.csv")
    grid = dict(prof.robust_sweep_levels)
    cells = 1 + sum(len(v) for v in grid.values())  # clean + every (perturbation, level)
    assert set(eps.policy) == {"pi0", "RobustVLA"} and len(eps) == 2 * cells * len(prof.tasks) * prof.robust_sweep_episodes
    assert set(eps.perturbation) == {"clean", *grid} and set(eps[eps.perturbation == "clean"].level) == {0.0}
    assert (eps.groupby(["perturbation", "level", "task", "index"]).seed.nunique() == 1).all()  # the same episode for both: paired
    report = (out / "robust_sweep.md").read_text()
    assert "robust x level" in report and "power" in report and "| action/gaussian | 5% |" in report
    assert (out / "fig_robust_sweep.png").stat().st_size > 1000
    _rebuild(prof, "07_robust_sweep", out)
    assert (out / "robust_sweep.md").read_text() == report


def _check_action_eps(out, prof):
    from robustvla.eval.action_eps import EPS_ROWS, eps_model_kwargs

    eps = pd.read_csv(out / "action_eps_episodes.csv")
    models = list(eps_model_kwargs(prof))
    assert list(dict.fromkeys(eps.policy)) == models and set(eps.perturbation) == set(EPS_ROWS)
    assert len(eps) == len(models) * len(EPS_ROWS) * len(prof.tasks) * prof.eps_ablation_episodes
    assert (eps.groupby(["perturbation", "task", "index"]).seed.nunique() == 1).all()  # paired
    losses = pd.read_csv(out / "action_eps_losses.csv")
    assert list(losses.policy) == models and (losses.frames == prof.heldout_loss_frames).all() and (losses.loss >= 0).all()
    assert len(set(losses.spec)) == len(models)  # each eps its own run
    report = (out / "action_eps.md").read_text()
    assert "**action average**" in report and "| paper, action average |" in report
    assert f"## Each model against pi0 on the 5 action rows (paired)" in report and all(f"| {m} | {len(prof.tasks) * 5 * prof.eps_ablation_episodes} |" in report for m in models[1:])
    averages = eps[eps.perturbation != "clean"].groupby("policy").success.mean()
    if averages.nunique() > 1:
        assert f"r stands on {len(models)} points" in report
    else:  # smoke models often all fail: r is undefined, and the report says why
        assert "is the same for all" in report and "r is undefined" in report
    assert (out / "fig_loss_success.png").stat().st_size > 1000
    _rebuild(prof, "09_action_eps", out)
    assert (out / "action_eps.md").read_text() == report


def _check_backbones(out, prof):
    from robustvla.eval.backbones import BACKBONES, backbones_config
    eps = pd.read_csv(out / "backbones_episodes.csv")
    rows = backbones_config(prof, ["x"]).perturbations  # smoke: clean and one row per modality
    assert "all" not in rows and set(eps.perturbation) == set(rows)
    assert list(dict.fromkeys(eps.policy)) == list(BACKBONES) and len(eps) == 3 * len(rows) * len(prof.tasks) * prof.backbone_episodes
    assert eps.groupby("policy").checkpoint.nunique().eq(1).all() and eps.checkpoint.nunique() == 3  # three trained policies
    sweep = pd.read_csv(out / "backbones_sweep_episodes.csv")
    assert set(sweep.policy) == {"pi0", "pi0-FAST"} and set(sweep.level) == {0.0, *prof.levels}
    assert sweep[sweep.policy == "pi0-FAST"].decode_failed.notna().all() and sweep[sweep.policy == "pi0"].decode_failed.isna().all()  # the level cells' decodes are counted too
    report = (out / "backbones.md").read_text()
    assert "| pi0-FAST |" in report and "comparable" in report and "pi0-FAST against pi0, paired per modality" in report and "s/query" in report
    heads = eps[eps.policy != "pi0"]  # the token heads count their undecodable sequences per episode; pi0 has no such counter
    assert heads.decode_failed.notna().all() and eps[eps.policy == "pi0"].decode_failed.isna().all() and (eps.queries > 0).all()
    assert "## Undecodable action sequences (token heads)" in report and "| OpenVLA-style | " in report.split("## Undecodable")[1]
    assert (out / "fig3c_backbones.png").stat().st_size > 1000 and (out / "fig_pi0_vs_fast.png").stat().st_size > 1000
    _rebuild(prof, "05_backbones", out)
    assert (out / "backbones.md").read_text() == report


def _check_openvla_table(out, prof):
    from robustvla.eval.backbones import OPENVLA_COLUMNS, byovla_rows
    eps = pd.read_csv(out / "openvla_table_episodes.csv")
    control, byovla, robust = OPENVLA_COLUMNS
    assert set(eps.policy) == set(OPENVLA_COLUMNS)
    visual = byovla_rows(prof)  # smoke: clean and the observation and environment rows among the profile's backbone rows
    assert len(visual) < len(byovla_rows()) and set(eps[eps.policy == byovla].perturbation) == set(visual)
    assert set(eps[eps.policy == robust].perturbation) == set(prof.backbone_perturbations)
    report = (out / "openvla_table.md").read_text()
    assert f"## {control} against {robust}" in report and f"## {control} against {byovla}" in report and "McNemar" in report
    assert "## Against the paper" in report and f"| {byovla} - {control} | BYOVLA's rows ({len(visual) - 1}) | {len(visual) - 1} |" in report  # one pair per visual row at smoke
    assert (out / "fig4a_openvla.png").stat().st_size > 1000
    probe = pd.read_csv(out / "byovla_probe_queries.csv")  # BYOVLA's probe around pi0 and around the control, every task, one episode each at smoke
    assert list(dict.fromkeys(probe.policy)) == ["pi0", control] and set(probe.task) == set(prof.tasks) and set(probe.episode) == {0}
    assert set(probe.kind) <= {"object", "background"} and (probe.delta >= 0).all() and (probe.sensitive == (probe.delta >= 0.002)).all()
    assert (probe.groupby(["policy", "task", "query"]).edited.first() == probe.groupby(["policy", "task", "query"]).sensitive.any()).all()  # edited exactly when a region is sensitive
    probe_report = (out / "byovla_probe.md").read_text()
    assert f"| {control} | {len(prof.tasks)} | " in probe_report and "| pi0 | " in probe_report and (out / "fig_byovla_probe.png").stat().st_size > 1000
    _rebuild(prof, "06_openvla_table", out)
    assert (out / "openvla_table.md").read_text() == report and (out / "byovla_probe.md").read_text() == probe_report


def _check_ucb_ablation(out, prof):
    from robustvla.eval.ucb_ablation import UCB_ROWS, ucb_model_kwargs

    eps = pd.read_csv(out / "ucb_ablation_episodes.csv")
    models = list(ucb_model_kwargs())
    assert list(dict.fromkeys(eps.policy)) == models and set(eps.perturbation) == set(UCB_ROWS)
    assert len(eps) == len(models) * len(UCB_ROWS) * len(prof.tasks) * prof.ucb_ablation_episodes and eps.spec.nunique() == len(models)  # each variant its own run
    assert (eps.groupby(["perturbation", "task", "index"]).seed.nunique() == 1).all()  # paired
    report = (out / "ucb_ablation.md").read_text()
    assert "**observation average**" in report and "| exp_coef=1.5 | the 6 observation rows | 6 |" in report and " / 90.0 |" in report
    assert (out / "fig_ucb_ablation.png").stat().st_size > 1000
    _rebuild(prof, "10_ucb_ablation", out)
    assert (out / "ucb_ablation.md").read_text() == report


def _check_fr5(out, prof):
    from robustvla.eval.fr5_eval import FR5_COLUMNS, FR5_MODALITY_ROWS, fr5_row_trials
    eps = pd.read_csv(out / "fr5_episodes.csv")
    assert set(eps.policy) == set(FR5_COLUMNS) and set(eps.suite) == {"fr5"} and set(eps.task) == set(prof.fr5_tasks)
    per_policy = sum(fr5_row_trials(prof.fr5_trials).values()) * len(prof.fr5_tasks)
    assert len(eps) == 3 * per_policy and set(eps.modality) == {"clean", *FR5_MODALITY_ROWS}
    assert "environment/external_force" not in set(eps.perturbation)  # no external force, as in the paper
    assert (eps.groupby(["perturbation", "task", "index"]).seed.nunique() == 1).all()  # paired
    report = (out / "fr5.md").read_text()
    assert "## Per task (successes / trials)" in report and "against pi0" in report and "| instruction | RobustVLA |" in report
    assert (out / "fig5_fr5.png").stat().st_size > 1000
    assert "## Training losses of the twin's RobustVLA" in report and (out / "fig_fr5_training_loss.png").stat().st_size > 1000  # its run is in the notebooks' store
    _rebuild(prof, "13_fr5", out)
    assert (out / "fr5.md").read_text() == report


def _check_fr5_scaling(out, prof):
    from robustvla.eval.fr5_eval import fr5_row_trials
    eps = pd.read_csv(out / "fr5_scaling_episodes.csv")
    assert set(eps.task) == {prof.fr5_scaling_task} and set(eps.demos) == set(prof.fr5_scaling_demos) and set(eps.column) == {"pi0", "RobustVLA"}
    assert len(eps) == 2 * len(prof.fr5_scaling_demos) * sum(fr5_row_trials(prof.fr5_trials).values())
    assert eps.groupby(["demos", "column"]).checkpoint.nunique().eq(1).all() and eps.checkpoint.nunique() == 2 * len(prof.fr5_scaling_demos)  # one model per (N, column)
    assert (eps.groupby(["perturbation", "index"]).seed.nunique() == 1).all()  # paired across policies and demo counts
    report = (out / "fr5_scaling.md").read_text()
    assert all(f"| {n} | RobustVLA |" in report for n in prof.fr5_scaling_demos) and "## Cost of this run" in report
    assert (out / "fig6_fr5_scaling.png").stat().st_size > 1000
    _rebuild(prof, "14_fr5_scaling", out)
    assert (out / "fr5_scaling.md").read_text() == report


def _check_libero_long(out, prof):
    from robustvla.eval.libero_long import LONG_COLUMNS

    eps = pd.read_csv(out / "libero_long_episodes.csv")
    rows = list(prof.long_perturbations)  # smoke: clean and one row per modality
    assert list(dict.fromkeys(eps.policy)) == list(LONG_COLUMNS) and set(eps.suite) == {prof.long_suite} and set(eps.task) == set(prof.long_tasks)
    assert set(eps.perturbation) == set(rows) and len(eps) == 2 * len(rows) * len(prof.long_tasks) * prof.long_episodes and eps.spec.nunique() == 2  # two fine-tunes of one LIBERO-long pi0
    assert (eps.groupby(["perturbation", "task", "index"]).seed.nunique() == 1).all()  # paired
    report = (out / "libero_long.md").read_text()
    assert "## Against the paper" in report and "| observation | 1 |" in report and "+39.93 pts |" in report and f"| all | {len(rows) - 1} |" in report
    assert "## The two fine-tunes" in report and "libero_10" in report and "## Cost of this run" in report
    table = _table_rows(report.split("## The table")[1].split("\n## ")[0])
    assert len(table) == len(rows) + 4 + 1 and table[0].startswith("| clean |")  # the rows, each modality's average, all
    assert (out / "fig_long.png").stat().st_size > 1000
    _rebuild(prof, "15_libero_long", out)
    assert (out / "libero_long.md").read_text() == report


def _check_pi0_vs_byovla(out, prof):
    eps = pd.read_csv(out / "pi0_vs_byovla_episodes.csv")
    table_rows = _table1_rows(prof)
    assert set(eps.policy) == {"pi0", "BYOVLA"} and len(eps) == len(table_rows) * len(prof.tasks) * (prof.table1_episodes + prof.table1_minor_episodes)
    report = (out / "pi0_vs_byovla.md").read_text()
    rows = _table_rows(report.split("## Per modality")[0])
    assert len(rows) == len(table_rows) + 4 + 1 and rows[0].startswith("| clean |")
    assert "The paper finds that BYOVLA helps on visual perturbations only" in report
    assert (out / "fig3b_pi0_vs_byovla.png").stat().st_size > 1000
    _rebuild(prof, "12_pi0_vs_byovla", out)
    assert (out / "pi0_vs_byovla.md").read_text() == report


def _check_inference_speed(out, prof):
    report = json.loads((out / "inference_speed.json").read_text())
    sequential = "BYOVLA(pi0), one pass per image"  # the published probe's cost structure, beside the batched one the evaluation runs
    assert set(report["query_seconds"]) == {"pi0", "RobustVLA", "BYOVLA(pi0)", sequential} and report["query_seconds"]["pi0"]["n"] == 3
    assert set(report["ratio_per_query"]) == {"pi0", "RobustVLA", sequential} and report["byovla_forward_passes_per_query"]["median"] >= 2
    assert report["byovla_batched_probe"] is True and report["byovla_sequential_label"] == sequential
    assert set(report["episodes"]["policy_seconds"]) == {"pi0", "RobustVLA", "BYOVLA(pi0)", sequential} and "estimate_with_dropped_parts" not in report
    md = (out / "inference_speed.md").read_text()
    assert "lower bound of the published 50.6x" in md and f"| {sequential} |" in md
    assert (out / "fig4b_inference_speed.png").stat().st_size > 1000


CHECKS = {"00_quickstart": _check_quickstart, "01_perturbations": _check_perturbations, "02_noise_sweep": _check_noise_sweep,
          "03_training_dynamics": _check_training_dynamics, "04_table1": _check_table1, "05_backbones": _check_backbones, "06_openvla_table": _check_openvla_table, "07_robust_sweep": _check_robust_sweep, "08_mixed": _check_mixed, "09_action_eps": _check_action_eps, "10_ucb_ablation": _check_ucb_ablation,
          "11_inference_speed": _check_inference_speed, "12_pi0_vs_byovla": _check_pi0_vs_byovla, "13_fr5": _check_fr5,
          "14_fr5_scaling": _check_fr5_scaling, "15_libero_long": _check_libero_long}


def test_every_notebook_has_its_output_check():
    assert sorted(CHECKS) == [nb.stem for nb in NOTEBOOKS]


@pytest.fixture(scope="module")
def notebooks_store(tmp_path_factory):
    """One sqlite MLflow store for every notebook: as under ``reproduce``, a notebook finds the
    runs an earlier one trained (and, through their content-hashed checkpoints, its cells)."""
    import os

    uri = f"sqlite:///{tmp_path_factory.mktemp('notebooks-mlflow') / 'mlflow.db'}"
    before = os.environ.get("MLFLOW_TRACKING_URI")
    os.environ["MLFLOW_TRACKING_URI"] = uri
    mlflow.set_tracking_uri(uri)
    yield uri
    if before is None:
        os.environ.pop("MLFLOW_TRACKING_URI", None)
    else:
        os.environ["MLFLOW_TRACKING_URI"] = before
    mlflow.set_tracking_uri(before or "")


@pytest.fixture(scope="module")
def notebooks_kernel(notebooks_store):
    """One kernel for the notebooks of this worker, started once the store is set (it inherits
    the environment): each notebook from an empty namespace, its imports paid once."""
    with shared_kernel() as kernel:
        yield kernel


@pytest.mark.parametrize("notebook", [pytest.param(p, id=p.stem, marks=[pytest.mark.xdist_group(OWN_GROUP[p.stem])] if p.stem in OWN_GROUP else []) for p in NOTEBOOKS])
def test_notebook_runs_at_smoke_and_writes_its_figures_and_tables(notebook, test_out, notebooks_kernel):
    """Each notebook at profile smoke writes its figures and its tables with the expected rows."""
    reports = test_out / "reports"
    executed = run_notebook(notebook, "smoke", reports_dir=reports, out_dir=test_out / "executed", kernel=notebooks_kernel)
    assert executed.exists()
    CHECKS[notebook.stem](reports / "smoke", get_profile("smoke"))


def _write_notebook(path, *cells, parameters="profile = 'cpu'\nfail = False"):
    import nbformat

    nb = nbformat.v4.new_notebook()
    p = nbformat.v4.new_code_cell(parameters)
    p.metadata["tags"] = ["parameters"]
    nb.cells = [p, *(nbformat.v4.new_code_cell(c) for c in cells)]
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nbformat.write(nb, path)
    return path


def test_failed_notebook_keeps_the_previous_good_copy(tmp_path):
    src = _write_notebook(tmp_path / "01_demo.ipynb", "assert not fail, 'asked to fail'")
    out = tmp_path / "out"
    good = run_notebook(src, "smoke", out_dir=out)
    before = good.read_text()
    with pytest.raises(Exception, match="asked to fail"):
        run_notebook(src, "smoke", out_dir=out, parameters={"fail": True})
    assert good.read_text() == before
    assert (out / "01_demo.failed.ipynb").exists()


def test_a_shared_kernel_runs_each_notebook_from_an_empty_namespace_and_survives_a_failure_and_a_death(tmp_path):
    """The same process (a module attribute the first set is still there), none of the previous
    notebook's names, the notebook's own folder as working directory; after a failing notebook
    and after one that kills the kernel, the next still runs."""
    import os

    (tmp_path / "nbs").mkdir()
    first = _write_notebook(tmp_path / "nbs" / "01_first.ipynb", "import json\njson._robustvla_mark = os_pid = __import__('os').getpid()\nleft_over = 1")
    second = _write_notebook(tmp_path / "nbs" / "02_second.ipynb", "import json, os\nassert 'left_over' not in globals() and 'os_pid' not in globals(), 'a name leaked'\n"
                             "assert json._robustvla_mark == os.getpid(), 'another process'\nassert os.getcwd() == " + repr(str(tmp_path / "nbs")) + "\nassert not fail, 'asked to fail'")
    dies = _write_notebook(tmp_path / "nbs" / "03_dies.ipynb", "import os\nos._exit(3)")
    fresh = _write_notebook(tmp_path / "nbs" / "04_fresh.ipynb", "import json\nassert not hasattr(json, '_robustvla_mark'), 'not a new process'\nassert profile == 'smoke'")
    out = tmp_path / "out"
    with shared_kernel() as kernel:
        run_notebook(first, "smoke", out_dir=out, kernel=kernel)
        run_notebook(second, "smoke", out_dir=out, kernel=kernel)
        with pytest.raises(Exception, match="asked to fail"):
            run_notebook(second, "smoke", out_dir=out, parameters={"fail": True}, kernel=kernel)
        assert (out / "02_second.ipynb").exists() and (out / "02_second.failed.ipynb").exists()
        run_notebook(first, "smoke", out_dir=out, kernel=kernel)  # after a failure
        with pytest.raises(Exception):
            run_notebook(dies, "smoke", out_dir=out, kernel=kernel)
        run_notebook(fresh, "smoke", out_dir=out, kernel=kernel)  # in a restarted kernel
    assert not (out / "03_dies.ipynb").exists() and (out / "04_fresh.ipynb").exists()
    assert not [p for p in os.listdir(tmp_path / "nbs") if "ipc" in p]  # the kernel's sockets are not in the notebooks' folder
