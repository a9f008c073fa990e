"""Bad input is refused before any work starts, with a ValueError-style message (hypothesis).

Cheap versions of the fault campaign's fuzzing (``benchmarks/faults.py --cases fuzz``): any input
is either accepted (work would start: stopped here by a sentinel) or refused by a
``ValueError`` / argparse usage error; never another exception from deep inside.
"""

from __future__ import annotations

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from robustvla import perturbations as P  # noqa: E402
from robustvla.eval import harness  # noqa: E402
from robustvla.eval.specs import PerturbationSpec  # noqa: E402

# derandomized: CI runs the same 60 generated cases every time (the campaign in benchmarks/faults.py draws new ones)
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), database=None, derandomize=True)


class WorkStarted(Exception):
    """Raised where the first episode would run."""


def _accepted_or_refused(fn) -> str:
    try:
        fn()
    except WorkStarted:
        return "accepted"
    except SystemExit as err:
        assert err.code == 2, f"exit code {err.code}"
        return "refused"
    except ValueError:
        return "refused"
    return "accepted"


spec_texts = st.builds(
    lambda name, level, params: name + (f"@{level}" if level is not None else "") + (":" + ",".join(f"{k}={v}" for k, v in params.items()) if params else ""),
    st.sampled_from(P.names() + ["action/nope", "nope"]),
    st.one_of(st.none(), st.sampled_from(["0.5", "-1", "nan", "inf", "x", "1e9"])),
    st.dictionaries(st.sampled_from(["sigma", "magnitude", "max_shift", "duration", "bogus"]), st.sampled_from(["0.1", "-3", "nan", "[1,2]", "x", "null"]), max_size=2),
)


@FUZZ
@given(spec_texts)
def test_perturbation_specs_are_accepted_or_refused_with_a_value_error(text):
    _accepted_or_refused(lambda: PerturbationSpec(text))


eval_flags = {
    "--tasks": ["0", "0-3", "9", "-1", "a", "3-1", ""],
    "--perturbation": ["clean", "action/gaussian@0.5", "action/nope", "mixed", "@"],
    "--episodes": ["1", "0", "-3", "x"],
    "--resolution": ["64", "0", "abc"],
    "--n-action-steps": ["5", "0", "x"],
    "--max-steps": ["10", "-5", "y"],
    "--workers": ["1", "0", "z"],
    "--executor": ["process", "slurm"],
    "--suite": ["libero_spatial", "nope"],
    "--profile": ["smoke", "huge"],
    "--policy": ["random", "/nonexistent/folder"],
}


@FUZZ
@given(st.dictionaries(st.sampled_from(sorted(eval_flags)), st.integers(0, 6), min_size=1, max_size=4))
def test_eval_arguments_are_accepted_or_refused_before_any_work(tmp_path_factory, monkeypatch_module, choice):
    from robustvla.cli import main

    argv = ["eval", "--results-dir", str(tmp_path_factory.getbasetemp() / "fuzz")]
    for flag, i in choice.items():
        argv += [flag, eval_flags[flag][i % len(eval_flags[flag])]]
    outcome = _accepted_or_refused(lambda: main(argv) and (_ for _ in ()).throw(ValueError("non-zero exit")))
    assert outcome in ("accepted", "refused")


@pytest.fixture(scope="module")
def monkeypatch_module():
    """Every sweep stops where its first episode (or its preflight) would start."""
    mp = pytest.MonkeyPatch()

    def no_work(*a, **k):
        raise WorkStarted

    mp.setattr(harness, "run_cells", no_work)
    mp.setattr(harness, "preflight_policies", no_work)
    import robustvla.eval.sweep as sweep

    mp.setattr(sweep, "run_cells", no_work)
    yield mp
    mp.undo()


def test_found_by_fuzzing_level_as_a_key_and_scalar_sweep_lists_are_clear_errors():
    from robustvla.eval.specs import PerturbationSpec
    from robustvla.eval.sweep import SweepConfig

    with pytest.raises(ValueError, match="name@level"):
        PerturbationSpec("action/gaussian:level=0.3")
    with pytest.raises(ValueError, match="list of strings"):
        SweepConfig.from_dict({"policies": 3})
    with pytest.raises(ValueError, match="list of strings"):
        SweepConfig.from_dict({"policies": ["expert"], "perturbations": 1.5})
    assert SweepConfig.from_dict({"policies": "expert"}).policies == ["expert"]
