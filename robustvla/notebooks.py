"""Batch execution of the notebooks with papermill (``robustvla reproduce``).

Each notebook in ``notebooks/`` runs with ``profile=<profile>`` (and ``reports_dir`` when
given); the executed copy goes to ``<reports>/<profile>/notebooks/``. It is written under a
temporary name and moved into place only when every cell succeeded, so a failed re-run never
replaces a good executed notebook (the failed one is kept as ``*.failed.ipynb``).
"""

from __future__ import annotations

import os
from pathlib import Path

from robustvla.profiles import PROJECT_ROOT, get_profile

NOTEBOOK_DIR = PROJECT_ROOT / "notebooks"


def list_notebooks(directory: Path = NOTEBOOK_DIR) -> list[Path]:
    return sorted(p for p in Path(directory).glob("[0-9]*.ipynb"))


def run_notebook(path: Path, profile: str, reports_dir: Path | None = None, out_dir: Path | None = None, parameters: dict | None = None) -> Path:
    """Execute one notebook with papermill; returns the executed copy. Raises on a failing cell."""
    import papermill as pm

    prof = get_profile(profile)
    base = Path(reports_dir) if reports_dir else PROJECT_ROOT / "reports"
    out_dir = Path(out_dir) if out_dir else base / prof.name / "notebooks"
    out_dir.mkdir(parents=True, exist_ok=True)
    final = out_dir / path.name
    tmp = out_dir / f".{path.stem}.running.ipynb"
    params = {"profile": prof.name, **(parameters or {})}
    if reports_dir:
        params["reports_dir"] = str(base)
    try:
        pm.execute_notebook(str(path), str(tmp), parameters=params, kernel_name="python3", cwd=str(path.parent), progress_bar=False)
    except BaseException:
        if tmp.exists():
            os.replace(tmp, out_dir / f"{path.stem}.failed.ipynb")
        raise
    os.replace(tmp, final)
    return final


def parse_parameters(items: list[str]) -> dict:
    """``NAME=VALUE`` strings as notebook parameters; a value that reads as a Python literal
    (``10``, ``0.5``, ``None``, ``[0, 1]``) is that literal, anything else a string."""
    import ast

    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.isidentifier():
            raise ValueError(f"notebook parameter {item!r} is not NAME=VALUE")
        try:
            out[name] = ast.literal_eval(value)
        except (ValueError, SyntaxError):
            out[name] = value
    return out


def notebook_parameters(path: Path) -> list[str]:
    """Names in a notebook's ``parameters`` cell."""
    import papermill as pm

    return list(pm.inspect_notebook(str(path)))


def reproduce(profile: str, notebooks: list[str] | None = None, reports_dir: Path | None = None, parameters: dict | None = None) -> list[Path]:
    """Run every notebook (or the named ones) at ``profile``, each with ``parameters`` (every
    name must be in each chosen notebook's parameters cell); returns the executed copies."""
    available = list_notebooks()
    if notebooks:
        by_name = {p.stem: p for p in available} | {p.name: p for p in available}
        unknown = [n for n in notebooks if n not in by_name]
        if unknown:
            raise ValueError(f"unknown notebooks {unknown}; valid: {[p.stem for p in available]}")
        chosen = [by_name[n] for n in notebooks]
    else:
        chosen = available
    for nb in chosen if parameters else []:
        names = notebook_parameters(nb)
        unknown = sorted(set(parameters) - set(names))
        if unknown:
            raise ValueError(f"{nb.stem} has no parameters {unknown}; valid: {names}")
    from tqdm.auto import tqdm

    done = []
    for nb in tqdm(chosen, desc=f"notebooks ({profile})", unit="nb"):
        done.append(run_notebook(nb, profile, reports_dir=reports_dir, parameters=parameters))
    return done
