"""The BDDL side of the distractor scenes: which objects a task lacks, and a task file with them.

A distractor is a movable object of *another* LIBERO task (a category of LIBERO's object
registry) that the task's scene lacks; :func:`write_distractor_bddl` writes a copy of the
task's BDDL file whose ``:objects`` also list them, for
:class:`~robustvla.envs.distractors.DistractorLiberoEnv` to build.

Example:
    >>> _object_categories("(:objects plate_1 - plate bowl_1 bowl_2 - akita_black_bowl)")
    ('plate', 'akita_black_bowl')

LIBERO's modules are imported inside the functions, after :func:`ensure_libero` has put
LIBERO on the path.
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

from robustvla.envs.libero_env import get_suite
from robustvla.envs.libero_setup import cache_root, ensure_libero


def bddl_cache_dir() -> Path:
    """Where generated BDDL files (tasks with distractors) are written: ``<package cache>/bddl_distractors``."""
    return cache_root() / "bddl_distractors"


#: categories too large to sit with two others within 15 cm of an object (measured collision
#: footprints: basket 17 x 16 cm, frying pan 36 x 20 cm, wooden tray 30 x 17 cm, plate ~20 cm)
LARGE_CATEGORIES = frozenset({"basket", "chefmate_8_frypan", "wooden_tray", "plate"})


def _objects_block(text: str) -> tuple[int, int]:
    """(start, end) of the ``(:objects ...)`` block of a BDDL text (end: its closing paren)."""
    start = text.find("(:objects")
    if start < 0:
        raise ValueError("no (:objects ...) block")
    depth = 0
    for i in range(start, len(text)):
        if text[i] == "(":
            depth += 1
        elif text[i] == ")":
            depth -= 1
            if depth == 0:
                return start, i
    raise ValueError("unbalanced (:objects ...) block")


def _object_categories(text: str) -> tuple[str, ...]:
    """The categories of a BDDL ``:objects`` block (``name1 name2 - category`` lines)."""
    start, end = _objects_block(text)
    tokens = text[start + len("(:objects"):end].split()
    return tuple(dict.fromkeys(tokens[i + 1].lower() for i, t in enumerate(tokens[:-1]) if t == "-"))


@functools.cache
def _task_categories() -> dict[str, tuple[str, ...]]:
    """bddl path -> the object categories of its ``:objects`` (every LIBERO task file)."""
    ensure_libero()
    from libero.libero import get_libero_path

    root = Path(get_libero_path("bddl_files"))
    return {str(p): _object_categories(p.read_text()) for p in sorted(root.glob("*/*.bddl"))}


def scene_categories(bddl_file: str | os.PathLike) -> set[str]:
    """Object and fixture categories of one task."""
    ensure_libero()
    from libero.libero.envs import bddl_utils

    p = bddl_utils.robosuite_parse_problem(str(bddl_file))
    return set(p["objects"]) | set(p["fixtures"])


def distractor_candidates(bddl_file: str | os.PathLike) -> list[str]:
    """Categories of movable objects of *other* LIBERO tasks that this task's scene lacks,
    registered in LIBERO's object registry, not too large (:data:`LARGE_CATEGORIES`)."""
    from libero.libero.envs.objects import get_object_dict

    registry = get_object_dict()
    here = scene_categories(bddl_file)
    others = {c for path, cats in _task_categories().items() if os.path.realpath(path) != os.path.realpath(bddl_file)
              for c in cats}
    return sorted(c for c in others if c in registry and c not in here and c not in LARGE_CATEGORIES)


def distractor_name(category: str) -> str:
    return f"{category}_distractor"


def write_distractor_bddl(bddl_file: str | os.PathLike, categories: Sequence[str],
                          cache_dir: str | os.PathLike | None = None) -> Path:
    """A copy of ``bddl_file`` whose ``:objects`` also lists one ``<category>_distractor``
    per category (no ``:init`` entry: they are placed by :class:`DistractorLiberoEnv`).
    Written once into ``cache_dir`` under a name derived from its content."""
    text = Path(bddl_file).read_text()
    _, end = _objects_block(text)
    lines = "".join(f"    {distractor_name(c)} - {c}\n" for c in categories)
    body = text[:end].rstrip() + "\n" + lines + "  " + text[end:]
    digest = hashlib.sha1(body.encode()).hexdigest()[:12]
    out_dir = Path(cache_dir) if cache_dir is not None else bddl_cache_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"{Path(bddl_file).stem[:80]}__{digest}.bddl"
    if not out.exists():
        tmp = out.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(body)
        os.replace(tmp, out)
    return out



def task_bddl(suite: str, task: int) -> str:
    """The BDDL file of LIBERO ``suite`` task ``task``."""
    ensure_libero()
    from libero.libero import get_libero_path

    t = get_suite(suite).get_task(int(task))
    return os.path.join(get_libero_path("bddl_files"), t.problem_folder, t.bddl_file)


__all__ = ["bddl_cache_dir", "LARGE_CATEGORIES", "distractor_candidates", "distractor_name", "scene_categories",
           "task_bddl", "write_distractor_bddl"]
