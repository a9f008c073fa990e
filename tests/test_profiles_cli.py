"""Profiles and the command line."""

from __future__ import annotations

import subprocess
import sys

import pytest

from robustvla.cli import main
from robustvla.profiles import PROFILES, get_profile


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
    with pytest.raises(SystemExit):
        main(["reproduce", "--profile", "huge"])
    assert main(["reproduce", "--profile", "smoke", "--notebooks", "04_table1", "-p", "methd=dr"]) == 2
    err = capsys.readouterr().err
    assert "04_table1 has no parameters ['methd']" in err and "'method'" in err
    assert main(["reproduce", "--profile", "smoke", "-p", "method"]) == 2
    assert "not NAME=VALUE" in capsys.readouterr().err


def test_notebook_parameters_parse_as_literals_or_strings():
    from robustvla.notebooks import parse_parameters

    assert parse_parameters(["episodes=10", "method=no_ucb", "levels=[0.5, 1.0]", "workers=None", "name=a=b"]) == {
        "episodes": 10, "method": "no_ucb", "levels": [0.5, 1.0], "workers": None, "name": "a=b"}
