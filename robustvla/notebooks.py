"""Batch execution of the notebooks with papermill (``robustvla reproduce``).

Each notebook in ``notebooks/`` runs with ``profile=<profile>`` (and ``reports_dir`` when
given); the executed copy goes to ``<reports>/<profile>/notebooks/``. It is written under a
temporary name and moved into place only when every cell succeeded, so a failed re-run never
replaces a good executed notebook (the failed one is kept as ``*.failed.ipynb``).

With ``progress=True`` the terminal shows the notebook, its current cell (papermill's progress
bar, named by the cell's ``# papermill_description=`` comment) and everything the cell prints,
including the progress bars of demos, training and sweeps with their ETAs. The kernel talks to
papermill over IPC sockets, not TCP: nothing readable on the network, and so no ipykernel
warning about unencrypted TCP.

``shared_kernel()`` runs several notebooks in one kernel, each from an empty namespace (the
tests: a kernel's first ``import lerobot.policies`` costs about 20 s of CPU on a 2-core machine,
paid once instead of once per notebook). ``reproduce`` gives each notebook a fresh kernel.
"""

from __future__ import annotations

import ast
import contextlib
import os
import sys
import uuid
from pathlib import Path

from jupyter_client import AsyncKernelManager

from robustvla.profiles import PROJECT_ROOT, get_profile

# tqdm in a kernel without ipywidgets warns once per notebook, then draws text bars (which we forward)
KERNEL_WARNING_FILTERS = "ignore:IProgress not found"


class IPCKernelManager(AsyncKernelManager):
    """A kernel on local IPC sockets (files in Jupyter's runtime folder) instead of TCP ports."""

    def __init__(self, **kwargs):
        super().__init__(transport="ipc", **kwargs)
        if not os.path.isabs(self.ip):  # jupyter_client's default, "kernel-ipc", is relative to each side's working directory
            from jupyter_core.paths import jupyter_runtime_dir

            os.makedirs(jupyter_runtime_dir(), exist_ok=True)
            self.ip = os.path.join(jupyter_runtime_dir(), f"robustvla-{uuid.uuid4().hex[:12]}-ipc")


@contextlib.contextmanager
def _kernel_warning_filters():
    """Warning filters for the kernels started inside (``PYTHONWARNINGS`` is read at start-up)."""
    old = os.environ.get("PYTHONWARNINGS")
    os.environ["PYTHONWARNINGS"] = ",".join(filter(None, [old, KERNEL_WARNING_FILTERS]))
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("PYTHONWARNINGS")
        else:
            os.environ["PYTHONWARNINGS"] = old

NOTEBOOK_DIR = PROJECT_ROOT / "notebooks"

# run in a shared kernel before each notebook: an empty namespace (imported modules stay loaded),
# no figures left open, the notebook's folder as the working directory
_RESET = "get_ipython().run_line_magic('reset', '-f')\nimport gc, os, sys\nif 'matplotlib.pyplot' in sys.modules: sys.modules['matplotlib.pyplot'].close('all')\nos.chdir({cwd!r}); del gc, os, sys; __import__('gc').collect()"


@contextlib.contextmanager
def shared_kernel():
    """One kernel that ``run_notebook(..., kernel=k)`` reuses; shut down on exit. It inherits this
    process's environment when it starts (the MLflow store, the results and data folders)."""
    from jupyter_core.utils import run_sync

    km = IPCKernelManager(kernel_name="python3")
    with _kernel_warning_filters():
        run_sync(km.start_kernel)(cwd=str(NOTEBOOK_DIR))
    try:
        yield km
    finally:
        run_sync(km.shutdown_kernel)(now=True)


def _reset_kernel(km, cwd: Path) -> None:
    """Restart ``km`` if it died, then empty its namespace (``_RESET``)."""
    from jupyter_client import BlockingKernelClient
    from jupyter_core.utils import run_sync

    if not run_sync(km.is_alive)():
        with _kernel_warning_filters():
            run_sync(km.restart_kernel)(now=True)
    kc = BlockingKernelClient()
    kc.load_connection_info(km.get_connection_info())
    kc.start_channels()
    try:
        kc.wait_for_ready(timeout=120)
        reply = kc.execute_interactive(_RESET.format(cwd=str(cwd)), timeout=120, output_hook=lambda msg: None)
        if reply["content"]["status"] != "ok":
            raise RuntimeError(f"could not reset the shared kernel: {reply['content'].get('evalue')}")
    finally:
        kc.stop_channels()


def list_notebooks(directory: Path = NOTEBOOK_DIR) -> list[Path]:
    return sorted(p for p in Path(directory).glob("[0-9]*.ipynb"))


def run_notebook(path: Path, profile: str, reports_dir: Path | None = None, out_dir: Path | None = None, parameters: dict | None = None, progress: bool = False, kernel=None) -> Path:
    """Execute one notebook with papermill; returns the executed copy. Raises on a failing cell.
    ``progress``: show the current cell and forward the cells' output to this terminal.
    ``kernel``: a ``shared_kernel()`` to run in (emptied first), else a fresh kernel."""
    import papermill as pm  # imports nbclient, IPython, ...: only when a notebook runs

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
        options = {"progress_bar": {"desc": path.stem}, "stdout_file": sys.stdout, "stderr_file": sys.stderr} if progress else {"progress_bar": False}
        if kernel is not None:
            _reset_kernel(kernel, path.parent)
            options["km"] = kernel  # papermill hands it to nbclient, which leaves a kernel it does not own running
        with _kernel_warning_filters():
            pm.execute_notebook(str(path), str(tmp), parameters=params, kernel_name="python3", cwd=str(path.parent), kernel_manager_class=IPCKernelManager, **options)
    except BaseException:
        if tmp.exists():
            os.replace(tmp, out_dir / f"{path.stem}.failed.ipynb")
        raise
    os.replace(tmp, final)
    return final


def parse_parameters(items: list[str]) -> dict:
    """``NAME=VALUE`` strings as notebook parameters; a value that reads as a Python literal
    (``10``, ``0.5``, ``None``, ``[0, 1]``) is that literal, anything else a string.

    >>> parse_parameters(["episodes=10", "method=no_ucb", "levels=[0.5, 1.0]"])
    {'episodes': 10, 'method': 'no_ucb', 'levels': [0.5, 1.0]}
    """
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
    import papermill as pm  # see run_notebook

    return list(pm.inspect_notebook(str(path)))


def choose_notebooks(notebooks: list[str] | None = None) -> list[Path]:
    """The named notebooks (stem or file name), or all of them; unknown names raise ValueError."""
    available = list_notebooks()
    if not notebooks:
        return available
    by_name = {p.stem: p for p in available} | {p.name: p for p in available}
    unknown = [n for n in notebooks if n not in by_name]
    if unknown:
        raise ValueError(f"unknown notebooks {unknown}; valid: {[p.stem for p in available]}")
    return [by_name[n] for n in notebooks]


def reproduce(profile: str, notebooks: list[str] | None = None, reports_dir: Path | None = None, parameters: dict | None = None, progress: bool = True) -> list[Path]:
    """Run every notebook (or the named ones) at ``profile``, each with ``parameters`` (every
    name must be in each chosen notebook's parameters cell); returns the executed copies.
    ``progress``: a line per notebook, then its cells and their output on this terminal."""
    chosen = choose_notebooks(notebooks)
    for nb in chosen if parameters else []:
        names = notebook_parameters(nb)
        unknown = sorted(set(parameters) - set(names))
        if unknown:
            raise ValueError(f"{nb.stem} has no parameters {unknown}; valid: {names}")
    done = []
    for i, nb in enumerate(chosen, 1):
        if progress:
            print(f"[{i}/{len(chosen)}] {nb.stem} (profile {profile})", file=sys.stderr, flush=True)
        done.append(run_notebook(nb, profile, reports_dir=reports_dir, parameters=parameters, progress=progress))
    return done
