"""One package cache root, read at each call: moving ``ROBUSTVLA_CACHE`` after import moves every cache."""

from __future__ import annotations


def test_every_cache_follows_robustvla_cache_set_after_import(tmp_path, monkeypatch):
    from robustvla.envs import distractor_bddl, fast_visuals, libero_setup

    monkeypatch.setenv("ROBUSTVLA_CACHE", str(tmp_path))
    assert libero_setup.cache_root() == tmp_path
    assert fast_visuals.cache_dir().parent == tmp_path / "fast_visuals"
    assert distractor_bddl.bddl_cache_dir() == tmp_path / "bddl_distractors"
    monkeypatch.setenv("ROBUSTVLA_CACHE", "")  # empty means unset: the default, not the working directory
    assert libero_setup.cache_root() == libero_setup.Path.home() / ".cache" / "robustvla"
