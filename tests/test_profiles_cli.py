"""Profiles and the command line."""

from __future__ import annotations

import subprocess
import sys

import pytest

from robustvla import pipeline
from robustvla.cli import main, parse_command
from robustvla.eval.specs import EnvSettings
from robustvla.profiles import PROFILES, get_profile
from robustvla.robust.trainer import TrainArgs


def test_profiles_exist_and_scale():
    assert set(PROFILES) == {"smoke", "cpu", "paper"}
    s, c, p = (get_profile(n) for n in ("smoke", "cpu", "paper"))
    assert s.episodes_per_cell < c.episodes_per_cell <= p.episodes_per_cell
    assert s.train_steps < c.train_steps and len(p.suites) == 4
    assert get_profile("smoke", workers=3).workers == 3


def test_unknown_profile_and_field():
    with pytest.raises(ValueError, match="valid profiles: smoke, cpu, paper"):
        get_profile("huge")
    with pytest.raises(ValueError, match="unknown profile fields"):
        get_profile("cpu", episodes=3)


def test_report_dir_is_per_profile(tmp_path):
    assert get_profile("smoke").report_dir(tmp_path) == tmp_path / "smoke"
    assert (tmp_path / "smoke").is_dir()


def test_help_lists_subcommands():
    out = subprocess.run([sys.executable, "-m", "robustvla.cli", "--help"], capture_output=True, text=True, check=True).stdout
    for cmd in ("envs", "quickstart", "reproduce", "view"):
        assert cmd in out


def test_cli_errors_are_clear(capsys):
    assert main(["envs", "--suite", "libero_nope"]) == 2
    assert "valid suites" in capsys.readouterr().err
    assert main(["reproduce", "--profile", "smoke", "--notebooks", "99_nope"]) == 2
    assert "valid:" in capsys.readouterr().err
    assert main(["reproduce", "--profile", "huge"]) == 2
    assert "unknown profile 'huge'; valid profiles: smoke, cpu, paper" in capsys.readouterr().err
    assert main(["reproduce", "--profile", "smoke", "--notebooks", "04_table1", "-p", "methd=dr"]) == 2
    err = capsys.readouterr().err
    assert "04_table1 has no parameters ['methd']" in err and "'columns'" in err
    assert main(["reproduce", "--profile", "smoke", "-p", "method"]) == 2
    assert "not NAME=VALUE" in capsys.readouterr().err
    for flag in ("--plan", "--from-committed"):  # neither honours a notebook parameter: refused, not silently ignored
        assert main(["reproduce", "--profile", "smoke", flag, "-p", "backbones=[]"]) == 2
        assert "-p backbones=[] applies to a notebook run only" in capsys.readouterr().err
    assert main(["eval", "--episodes", "many"]) == 2
    assert "`episodes`: Couldn't parse 'many' into an int" in capsys.readouterr().err
    assert main(["demos", "--resolution", "8"]) == 2
    assert "resolution must be between 32 and 512 pixels, got 8" in capsys.readouterr().err
    assert main(["train", "--dataset", "d", "--normalization", "MINMAX"]) == 2
    assert "valid: MEAN_STD, QUANTILES" in capsys.readouterr().err
    assert main(["train"]) == 2
    assert "`dataset`" in capsys.readouterr().err
    assert main(["nope"]) == 2
    assert "valid: envs, quickstart" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse's own message for a flag no config has
        main(["eval", "--bogus", "1"])


def test_flags_defaults_and_help_come_from_the_configs():
    from robustvla.cli.flags import build_parser
    from robustvla.data.demos import DemoConfig

    demos = parse_command("demos", [])
    assert demos.demo_config() == pipeline.demo_config("cpu") and demos.object_shift == DemoConfig().object_shift
    assert parse_command("demos", ["--object-shift", "0.03"]).object_shift == 0.03
    help_text = build_parser(type(demos), "robustvla demos").format_help()
    assert "max xy displacement (m) of each movable object at the start (default: 0.02)" in " ".join(help_text.split())
    train = parse_command("train", ["--dataset", "d"])
    assert train.train_args() == TrainArgs(dataset="d")  # the cpu profile's sizes are TrainArgs' defaults


@pytest.mark.parametrize("name", ["smoke", "cpu", "paper"])
def test_profile_sets_every_default_it_covers(name):
    prof = get_profile(name)
    ev = parse_command("eval", ["--profile", name])
    assert ev.env == EnvSettings(resolution=prof.resolution, lite=prof.lite_render, fast_visuals=prof.fast_visuals, n_action_steps=prof.n_action_steps, max_steps=prof.eval_max_steps,
                                 envs_per_worker=prof.envs_per_worker)
    assert (ev.tasks, ev.episodes, ev.workers, ev.profile) == (list(prof.tasks), prof.episodes_per_cell, prof.workers, name)
    tr = parse_command("train", ["--profile", name, "--dataset", "d"])
    assert (tr.size, tr.steps, tr.batch_size, tr.chunk_size, tr.n_action_steps, tr.profile) == (prof.policy_size, prof.train_steps, prof.batch_size, prof.chunk_size, prof.n_action_steps, name)
    assert parse_command("demos", ["--profile", name]).demo_config() == pipeline.demo_config(prof)
    assert parse_command("eval", ["--profile", name, "--resolution", "96"]).env.resolution == 96  # a flag beats the profile


def test_documented_spellings_still_parse():
    ev = parse_command("eval", ["--policy", "mlflow:abc", "expert", "--tasks", "0-2,5", "--perturbation", "action/gaussian@0.5", "mixed",
                                "--seed", "3", "--n-action-steps", "2", "--max-steps", "none", "--record", "0", "--results-dir", "/tmp/r"])
    assert (ev.policies, ev.tasks, ev.perturbations, ev.base_seed, ev.record_episodes) == (["mlflow:abc", "expert"], [0, 1, 2, 5], ["action/gaussian@0.5", "mixed"], 3, 0)
    assert (ev.env.n_action_steps, ev.env.max_steps, str(ev.results_dir)) == (2, None, "/tmp/r")
    tr = parse_command("train", ["--profile", "smoke", "--dataset", "d", "--batch-size", "8", "--checkpoint_every=3", "--no-progress", "--no-resume", "--force", "--init-from", "mlflow:x"])
    assert (tr.batch_size, tr.checkpoint_every, tr.progress, tr.resume, tr.force, tr.init_from) == (8, 3, False, False, True, "mlflow:x")
    assert parse_command("demos", ["--full-visuals", "--tasks", "[0, 3]"]).demo_config().fast_visuals is False
    assert parse_command("demos", ["--tasks", "[0, 3]"]).tasks == (0, 3)
    rep = parse_command("reproduce", ["--notebooks", "04_table1", "-p", "method=dr", "-p", "episodes=5"])
    assert (rep.notebooks, rep.param, rep.plan) == (["04_table1"], ["method=dr", "episodes=5"], False)
    assert parse_command("reproduce", ["--notebooks", "04_table1", "--plan"]).plan is True
    assert str(parse_command("sweep", ["grid.yaml", "--profile", "smoke"]).config) == "grid.yaml"


@pytest.mark.slow
def test_eval_at_the_smoke_profile_takes_its_resolution_and_action_steps(tmp_path, mlflow_store, capsys):
    import json

    assert main(["eval", "--profile", "smoke", "--policy", "random", "--episodes", "1", "--results-dir", str(tmp_path)]) == 0
    (cell,) = [json.loads(f.read_text()) for f in tmp_path.glob("*/cell.json")]
    prof = get_profile("smoke")
    assert cell["env"]["resolution"] == prof.resolution == 64 and cell["env"]["n_action_steps"] == prof.n_action_steps
    assert cell["env"]["max_steps"] == prof.eval_max_steps and cell["episodes"] == 1
    assert "random" in capsys.readouterr().out


def test_reproduce_plan_says_what_is_missing_and_computes_nothing(tmp_path, mlflow_store, monkeypatch, capsys):
    import mlflow

    monkeypatch.setenv("ROBUSTVLA_DATA", str(tmp_path / "data"))
    monkeypatch.setenv("ROBUSTVLA_RESULTS", str(tmp_path / "results"))
    assert main(["reproduce", "--profile", "smoke", "--plan"]) == 0
    out = capsys.readouterr().out
    for nb in ("00_quickstart", "01_perturbations", "02_noise_sweep", "03_training_dynamics", "04_table1", "05_backbones", "06_openvla_table", "07_robust_sweep", "08_mixed", "09_action_eps", "10_ucb_ablation", "11_inference_speed", "12_pi0_vs_byovla", "13_fr5", "14_fr5_scaling", "15_libero_long"):
        assert f"\n{nb}: about " in out
    assert "demos libero_spatial_t0_2ep_64px_fast_s0: missing; to do: 2 demo episodes" in out
    assert "train baseline (baseline, 20 steps): missing; to do: 20 training steps" in out
    # smoke's Table 1: pi0, BYOVLA, w/o UCB, RobustVLA and the second seeds of pi0 and RobustVLA,
    # 18 rows x 1 task x 1 episode each; every fine-tune after the baseline (BYOVLA trains nothing)
    # 03 lists RobustVLA at both seeds and w/o UCB again (Table 1's own runs); 07, 08 and 11 list pi0 and RobustVLA again, 12 pi0; 09 pi0 and its three RobustVLA eps models;
    # 05 the three backbones' controls, 06 OpenVLA-style's control and RobustVLA and pi0's control (its probe), 02 pi0's and OpenVLA-style's controls,
    # 13 the FR5 pi0's control and RobustVLA, 14 both at each of the two demo counts; 10 pi0, RobustVLA and the three UCB variants; 15 LIBERO-long's control and RobustVLA
    assert out.count("fine-tune (") == 5 + 3 + 2 + 2 + 2 + 1 + 4 + 3 + 3 + 2 + 2 + 4 + 5 + 2 and "train exp_coef=1.5 fine-tune (robustvla, 4 steps)" in out and "train eps=0.03 fine-tune" not in out and "train RobustVLA (seed 1) fine-tune (robustvla, 4 steps)" in out
    assert "train eps=0.015 fine-tune (robustvla, 4 steps)" in out and "held-out demos libero_spatial_t0_1ep_64px_fast_s1: missing" in out
    assert "mixed-perturbation cells: 0/3 cells complete, 0/3 episodes (3 policies not trained yet)" in out
    assert "Table 1 cells at 1 paired episodes per (task, row): 0/42 cells complete, 0/42 episodes (6 policies not trained yet)" in out
    # BYOVLA's episodes are counted apart, at their own (probe-bound) rate: its Table 1 column, its mixed cell
    assert "0/42 episodes (6 policies not trained yet); to do: 42 evaluation episodes (7 of them BYOVLA's)" in out
    assert "0/3 episodes (3 policies not trained yet); to do: 3 evaluation episodes (1 of them BYOVLA's)" in out
    from robustvla.eval.render_check import FULL_LABEL, TABLE1_LABEL, render_check_configs
    from robustvla.reproduce_plan import BYOVLA_EPISODES_PER_MIN, EVAL_EPISODES_PER_MIN, FULL_SCENE_EPISODES_PER_MIN, Item, _cells_item

    assert Item("x", "y", episodes=10, byovla_episodes=4).hours * 60 == pytest.approx(6 / EVAL_EPISODES_PER_MIN + 4 / BYOVLA_EPISODES_PER_MIN)
    # the render check's full-scene cells are counted at the full scene's (lower) rate, its Table 1 cells at the plain one
    scenes = {label: _cells_item(label, cfg) for label, cfg in render_check_configs("smoke", "random").items()}
    assert scenes[FULL_LABEL].episodes_per_min == FULL_SCENE_EPISODES_PER_MIN < EVAL_EPISODES_PER_MIN == scenes[TABLE1_LABEL].episodes_per_min
    assert scenes[FULL_LABEL].hours * 60 == pytest.approx(scenes[FULL_LABEL].episodes / FULL_SCENE_EPISODES_PER_MIN) and scenes[FULL_LABEL].episodes == 3
    # the fine-tunes 07, 08, 09, 11 and 12 share with 04_table1 counted once; 09 adds two eps models and the held-out demos,
    # 05 and 06 two backbone baselines (20 steps) with their controls and RobustVLA(OpenVLA-style) (4 steps)
    # 15: its own libero_10 demo (1), a pi0 from scratch (20 steps) and two fine-tunes (4 each), 2 x 5 episodes (clean + one row per modality at smoke)
    assert "demos libero_10_t0_1ep_64px_fast_s0: missing; to do: 1 demo episodes" in out and "train LIBERO-long RobustVLA fine-tune (robustvla, 4 steps): missing (after the baseline)" in out
    assert "LIBERO-long episodes: 0/10 cells complete, 0/10 episodes (2 policies not trained yet)" in out
    # 06's probe: clean BYOVLA episodes around pi0 and around OpenVLA-style, 1 per task at smoke, run every time
    assert "BYOVLA probe episodes around OpenVLA-style (clean): missing; to do: 1 evaluation episodes (1 of them BYOVLA's)" in out
    assert "total: 10 demo episodes, 224 training steps and 230 evaluation episodes to compute" in out  # 04 on its 7 smoke rows (clean, one per modality and the other two unseen ones): 6 x 7; 05 and 06 on the smoke rows (clean + one per modality): 3 x 5, 2 x 5 and BYOVLA on 3, and 06's 2 probe episodes; 10: 3 UCB variants x 4 steps, 5 models x 7 rows; 03 trains nothing of its own (it was 2 x 20 steps from scratch); 14: 1 + 3 demos, 2 x 20 + 4 x 4 steps, 32 trials; 13: 2 FR5 demos, 28 steps, 24 trials; 04: 3 render-check episodes
    assert not (tmp_path / "data").exists() and not (tmp_path / "results").exists()
    assert mlflow.search_runs(search_all_experiments=True, output_format="list") == []


def test_reproduce_from_committed_rebuilds_what_has_data_and_skips_the_rest(tmp_path, capsys):
    import pandas as pd

    from robustvla.eval.table1 import Table1Column, Table1Run

    rows = [{"policy": pol, "suite": "libero_spatial", "task": 0, "perturbation": p, "index": 0, "seed": 1, "init_state": 0, "success": ok, "length": 9,
             "failure_reason": None, "error": None, "outcome": "success" if ok else "failure"} for pol, p, ok in (("pi0", "clean", True), ("RobustVLA", "clean", True), ("pi0", "action/gaussian", False), ("RobustVLA", "action/gaussian", True))]
    training = pd.DataFrame([{"policy": "pi0 baseline", "run": "r", "start": "scratch", "method": "baseline", "steps": 20, "lr": 3e-4, "warmup": 2, "min_lr": 3e-5, "minutes": 0.1, "steps_per_s": 6.0, "losses": "clean 0.5", "pulls": ""}])
    (tmp_path / "smoke").mkdir()
    columns = [Table1Column("pi0", "baseline", 1, spec="mlflow:a", run="a", status="evaluated"), Table1Column("RobustVLA", "robustvla", 1, spec="mlflow:b", run="b", status="evaluated")]
    Table1Run(profile="smoke", baseline="mlflow:base", suite="libero_spatial", tasks=[0], finetune_steps=4, finetune_lr=1e-4, machine="m", parameters={}, columns=columns,
              episode_rows=pd.DataFrame(rows), training=training, budget=pd.DataFrame()).save(tmp_path / "smoke")
    assert main(["reproduce", "--profile", "smoke", "--reports-dir", str(tmp_path), "--from-committed"]) == 0
    out = capsys.readouterr().out
    assert "00_quickstart: skipped" in out and "01_perturbations: skipped" in out and "02_noise_sweep: skipped (no committed data yet" in out
    assert "04_table1: rebuilt table1.md, table1.png" in out
    report = (tmp_path / "smoke" / "table1.md").read_text()
    assert "| action/gaussian | 0% [0, 79] | 100% [21, 100] |" in report
    assert "No other method evaluated: only the control and RobustVLA." in report and "RobustVLA not evaluated" not in report
    assert (tmp_path / "smoke" / "table1.png").stat().st_size > 1000


def test_notebook_parameters_parse_as_literals_or_strings():
    from robustvla.notebooks import parse_parameters

    assert parse_parameters(["workers=None", "name=a=b", "tasks=0-3"]) == {"workers": None, "name": "a=b", "tasks": "0-3"}


def test_the_plan_prices_token_head_episodes_and_steps_at_their_measured_cost(mlflow_store):
    """An OpenVLA-style episode queries and renders at every step: the plan prices it (and a
    pi0-FAST one, and their baseline steps) at the side-by-side ratio to pi0's
    (benchmarks/backbone_costs.py), not at pi0's rate."""
    from robustvla.reproduce_plan import BACKBONE_EPISODE_COST, BACKBONE_TRAIN_STEP_COST, TRAIN_STEPS_PER_S, Item, _train_item
    from robustvla.robust.trainer import TrainArgs

    pi0, vla = Item("cells", "missing", episodes=160), Item("cells", "missing", episodes=160, episode_cost=BACKBONE_EPISODE_COST["openvla"])
    assert BACKBONE_EPISODE_COST["openvla"] > 1 and vla.hours == pytest.approx(BACKBONE_EPISODE_COST["openvla"] * pi0.hours)
    # BYOVLA around OpenVLA-style at its rate in operation; around pi0-FAST (never run) at BYOVLA(pi0)'s over the episode ratio
    from robustvla.reproduce_plan import BYOVLA_EPISODES_PER_MIN, BYOVLA_EPISODES_PER_MIN_BY_BACKBONE, EVAL_EPISODES_PER_MIN, byovla_rate
    assert byovla_rate("pi0") == BYOVLA_EPISODES_PER_MIN and byovla_rate("openvla") == BYOVLA_EPISODES_PER_MIN_BY_BACKBONE["openvla"]
    assert byovla_rate("pi0_fast") == pytest.approx(BYOVLA_EPISODES_PER_MIN / BACKBONE_EPISODE_COST["pi0_fast"])
    assert Item("cells", "missing", episodes=30, byovla_episodes=20, byovla_per_min=byovla_rate("openvla")).hours * 60 == pytest.approx(10 / EVAL_EPISODES_PER_MIN + 20 / BYOVLA_EPISODES_PER_MIN_BY_BACKBONE["openvla"])
    for policy in ("pi0", "pi0_fast", "openvla"):
        item, spec = _train_item("baseline", TrainArgs(dataset="/nowhere/demos", policy=policy, steps=600), [])
        assert spec is None and item.found == "missing" and item.steps_per_s == pytest.approx(TRAIN_STEPS_PER_S / BACKBONE_TRAIN_STEP_COST[policy])
    # a robust fine-tune at its backbone's rate measured in operation (OpenVLA-style's bin search), else at pi0's
    from robustvla.reproduce_plan import ROBUST_TRAIN_STEPS_PER_S, ROBUST_TRAIN_STEPS_PER_S_BY_BACKBONE
    rates = {p: _train_item("RobustVLA", TrainArgs(dataset="/nowhere/demos", policy=p, method="robustvla", steps=600), [])[0].steps_per_s for p in ("pi0", "openvla", "pi0_fast")}
    assert rates == {"pi0": ROBUST_TRAIN_STEPS_PER_S, "openvla": ROBUST_TRAIN_STEPS_PER_S_BY_BACKBONE["openvla"], "pi0_fast": ROBUST_TRAIN_STEPS_PER_S}
    assert "pi0_fast" not in ROBUST_TRAIN_STEPS_PER_S_BY_BACKBONE  # never run robustly: priced at pi0's
