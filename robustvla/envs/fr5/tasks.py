"""The paper's four real-world FR5 tasks (Sec. 5.3) and their geometric success predicates.

======= ===================== ====================================================== =================
task id name                  instruction                                            success
======= ===================== ====================================================== =================
0       ``bowl_on_plate``     pick up the blue bowl on the blue plate                bowl on plate
1       ``random_colors``     pick up the bowl on the plate (colours drawn per       bowl on plate
                              episode from :data:`PALETTE`)
2       ``bread_on_plate``    place the bread on the plate (a rigid bread proxy)     bread on plate
3       ``cup_next_to_plate`` place the green cup next to the green plate            cup next to plate
======= ===================== ====================================================== =================

Predicates (world frame; object frames sit at the centre of their base, see
:mod:`~robustvla.envs.fr5.objects`); every one also needs the object let go (no finger
touches it) and upright (its axis within :data:`MAX_TILT_DEG` of vertical):

- **on(obj, plate)**: the object's centre within :data:`ON_XY` = 5 cm of the plate's centre
  (horizontally) and its base within [-0.5, +1.5] cm of the plate's top;
- **next_to(cup, plate)**: the cup stands on the table (base within [-0.5, +1.0] cm of the
  table top) and the gap between the cup's wall and the plate's rim is at most
  :data:`NEXT_TO_GAP` = 8 cm and at least -0.5 cm (touching, not on it): centre distance in
  [r_plate + r_cup - 0.005, r_plate + r_cup + 0.08] = [12.5, 21] cm.

Example:
    >>> TASKS[0].instruction
    'pick up the blue bowl on the blue plate'
    >>> task_index("fr5_bread_on_plate"), task_index(3)
    (2, 3)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robustvla.envs.fr5.objects import OBJECTS

ON_XY = 0.05  # m
ON_Z = (-0.005, 0.015)  # m: the object's base above the plate's top
NEXT_TO_GAP = 0.08  # m: widest gap between the cup's wall and the plate's rim
NEXT_TO_OVERLAP = 0.005  # m: the cup may touch the rim this much (contact)
TABLE_Z = (-0.005, 0.010)  # m: the cup's base above the table top
MAX_TILT_DEG = 20.0

BLUE = (0.12, 0.32, 0.86, 1.0)
GREEN = (0.16, 0.66, 0.26, 1.0)
WHITE = (0.93, 0.93, 0.90, 1.0)
BREAD = (0.80, 0.58, 0.30, 1.0)
#: the colours task 1 (``random_colors``) draws bowl and plate from (two different ones)
PALETTE: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.15, 0.13, 1.0), "orange": (0.95, 0.55, 0.10, 1.0), "yellow": (0.95, 0.85, 0.15, 1.0),
    "green": GREEN, "blue": BLUE, "purple": (0.50, 0.22, 0.70, 1.0), "pink": (0.95, 0.50, 0.70, 1.0),
    "white": WHITE, "black": (0.10, 0.10, 0.10, 1.0), "brown": (0.45, 0.28, 0.14, 1.0),
}


@dataclass(frozen=True)
class FR5Task:
    """One task: its objects (instance name -> shape, colour), the moved object, the relation."""

    name: str
    instruction: str
    objects: tuple[tuple[str, str, tuple[float, float, float, float]], ...]  # (instance, shape, rgba)
    moved: str
    target: str
    relation: str  # "on" | "next_to"
    random_colors: bool = False


TASKS: tuple[FR5Task, ...] = (
    FR5Task("bowl_on_plate", "pick up the blue bowl on the blue plate",
            (("bowl", "bowl", BLUE), ("plate", "plate", BLUE)), "bowl", "plate", "on"),
    FR5Task("random_colors", "pick up the bowl on the plate",
            (("bowl", "bowl", BLUE), ("plate", "plate", BLUE)), "bowl", "plate", "on", random_colors=True),
    FR5Task("bread_on_plate", "place the bread on the plate",
            (("bread", "bread", BREAD), ("plate", "plate", WHITE)), "bread", "plate", "on"),
    FR5Task("cup_next_to_plate", "place the green cup next to the green plate",
            (("cup", "cup", GREEN), ("plate", "plate", GREEN)), "cup", "plate", "next_to"),
)
TASK_NAMES = tuple(t.name for t in TASKS)
SUITE = "fr5"
MAX_STEPS = 300  # 15 s at 20 Hz


def task_index(task: int | str) -> int:
    """A task id from an id (0..3), a name (``bowl_on_plate``) or an env name (``fr5_bowl_on_plate``)."""
    if isinstance(task, (int, np.integer)) and not isinstance(task, bool):
        if 0 <= int(task) < len(TASKS):
            return int(task)
    elif isinstance(task, str):
        name = task[len(SUITE) + 1:] if task.startswith(SUITE + "_") else task
        if name in TASK_NAMES:
            return TASK_NAMES.index(name)
        if name.isdigit() and int(name) < len(TASKS):
            return int(name)
    raise ValueError(f"unknown FR5 task {task!r}; valid: ids 0..{len(TASKS) - 1} or names "
                     f"{', '.join(SUITE + '_' + n for n in TASK_NAMES)}")


def tilt_deg(xmat: np.ndarray) -> float:
    """Angle (deg) between a body's z axis and the world's vertical."""
    return float(np.degrees(np.arccos(np.clip(np.asarray(xmat).reshape(3, 3)[2, 2], -1.0, 1.0))))


def on_plate(obj_pos, obj_xmat, plate_pos, held: bool) -> bool:
    """``on(obj, plate)`` (see the module): centre within ON_XY, base on the plate's top, upright, let go."""
    obj_pos, plate_pos = np.asarray(obj_pos), np.asarray(plate_pos)
    dz = obj_pos[2] - (plate_pos[2] + OBJECTS["plate"].height)
    return bool(not held and np.linalg.norm(obj_pos[:2] - plate_pos[:2]) <= ON_XY and ON_Z[0] <= dz <= ON_Z[1]
                and tilt_deg(obj_xmat) <= MAX_TILT_DEG)


def next_to_plate(cup_pos, cup_xmat, plate_pos, table_top: float, held: bool) -> bool:
    """``next_to(cup, plate)`` (see the module): on the table, wall within NEXT_TO_GAP of the rim, upright, let go."""
    cup_pos, plate_pos = np.asarray(cup_pos), np.asarray(plate_pos)
    reach = OBJECTS["plate"].radius + OBJECTS["cup"].radius
    d = float(np.linalg.norm(cup_pos[:2] - plate_pos[:2]))
    dz = cup_pos[2] - table_top
    return bool(not held and reach - NEXT_TO_OVERLAP <= d <= reach + NEXT_TO_GAP and TABLE_Z[0] <= dz <= TABLE_Z[1]
                and tilt_deg(cup_xmat) <= MAX_TILT_DEG)


__all__ = ["FR5Task", "MAX_STEPS", "NEXT_TO_GAP", "ON_XY", "PALETTE", "SUITE", "TASKS", "TASK_NAMES", "next_to_plate",
           "on_plate", "task_index", "tilt_deg"]
