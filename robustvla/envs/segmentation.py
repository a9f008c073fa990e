"""Which scene instance each pixel of a LIBERO camera shows: the raw robosuite instances (and of
the FR5 twin's cameras: its root bodies).

robosuite names an *instance* per model of the scene (every LIBERO object and fixture, the
robot arm, its mount and its gripper) and knows its geoms
(``model.geom_ids_to_instances``). LIBERO's ``get_segmentation_instances`` merges every id
above the robot's into one, so this reads the raw ids instead: a geom-id render of the camera
(:func:`robustvla.envs.camera.segmentation`) mapped to instances. Geoms that belong to no
instance (the arena: floor, walls, the table) are grouped by their root body and named
``background/<root body>`` (``background/world`` holds the floor and walls).

:func:`task_regions` splits a frame into the regions a run-time intervention may edit:
``object`` regions (instances that are neither the robot nor one of the task's objects of
interest, the BDDL ``:obj_of_interest``) and ``background`` regions. Masks are in the env's
frame orientation (:class:`~robustvla.envs.LiberoEnv`: MuJoCo's frame buffer rotated by 180
degrees), so ``mask`` indexes ``obs["pixels"][camera]`` directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from robustvla.envs.camera import segmentation
from robustvla.envs.libero_env import CAMERAS

KINDS = ("object", "background")
BACKGROUND = "background/"


@dataclass(frozen=True)
class Region:
    """One region of a frame: an instance's pixels (``object``) or an arena part's (``background``)."""

    name: str
    kind: str
    mask: np.ndarray  # bool (H, W), the env's frame orientation

    @property
    def pixels(self) -> int:
        return int(self.mask.sum())


def _libero_base(env):
    base = getattr(env, "unwrapped", env)
    if not hasattr(base, "robosuite_env"):
        raise ValueError(f"instance segmentation needs a LIBERO env (robustvla.envs.LiberoEnv) or the FR5 twin (FR5Env), got {type(base).__name__}")
    return base


def _fr5_base(env):
    base = getattr(env, "unwrapped", env)
    return base if hasattr(base, "render_segmentation") and hasattr(base, "spec_task") else None


FR5_ROBOT_ROOT = "base"  # the FR5 twin's arm, tool and gripper hang from this body


def robot_instances(env) -> set[str]:
    """robosuite's instance names of the robot: the arm, its mount and its gripper (the FR5
    twin: its root body)."""
    if _fr5_base(env) is not None:
        return {FR5_ROBOT_ROOT}
    rs = _libero_base(env).robosuite_env
    return {name for robot in rs.model.mujoco_robots for name in [robot.name] + [m.name for m in robot.models]}


def _fr5_instance_labels(base, camera: str) -> tuple[np.ndarray, list[str]]:
    """The FR5 twin's instances are its root bodies: the robot, each free object (task objects
    and clutter), and ``background/world`` (the table, the floor, the walls)."""
    geoms = base.render_segmentation(camera)
    model = base.model
    names: list[str] = []
    index: dict[str, int] = {}
    lut = np.full(model.ngeom + 1, -1, dtype=np.int64)
    for g in np.unique(geoms[geoms >= 0]):
        root = int(model.body_rootid[model.geom_bodyid[g]])
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, root) or f"body{root}"
        inst = BACKGROUND + name if root == 0 else name
        if inst not in index:
            index[inst] = len(names)
            names.append(inst)
        lut[g + 1] = index[inst]
    return lut[geoms + 1], names


def instance_labels(env, camera: str = "image") -> tuple[np.ndarray, list[str]]:
    """``(labels, names)``: the index into ``names`` of the instance each pixel of ``camera``
    (an env camera key, e.g. ``image``) shows, -1 where no geom is seen; ``names`` are
    robosuite's instance names, then the ``background/<root body>`` groups. Rendered at the
    env's resolution from the simulator's current state, in the env's frame orientation."""
    fr5 = _fr5_base(env)
    if fr5 is not None:
        return _fr5_instance_labels(fr5, camera)
    base = _libero_base(env)
    if camera not in CAMERAS:
        raise ValueError(f"unknown camera {camera!r}; valid cameras: {list(CAMERAS)}")
    res = int(base.resolution)
    geoms = segmentation(base.sim, CAMERAS[camera], res, res)[::-1, ::-1]  # MuJoCo rows bottom-up -> env frame
    model = base.sim.model._model
    rs = base.robosuite_env
    names = list(rs.model.instances_to_ids)
    index = {n: i for i, n in enumerate(names)}
    geom_instance = rs.model.geom_ids_to_instances
    lut = np.full(model.ngeom + 1, -1, dtype=np.int64)  # geom id + 1 -> label (slot 0: no geom)
    for g in np.unique(geoms[geoms >= 0]):
        inst = geom_instance.get(int(g))
        if inst is None:  # an arena geom: grouped by its root body
            root = int(model.body_rootid[model.geom_bodyid[g]])
            inst = BACKGROUND + (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, root) or f"body{root}")
            if inst not in index:
                index[inst] = len(names)
                names.append(inst)
        lut[g + 1] = index[inst]
    return lut[geoms + 1], names


def objects_of_interest(env) -> list[str]:
    """The task's objects of interest (BDDL ``:obj_of_interest``, as LIBERO parsed them; the FR5
    twin: its task's objects, e.g. the bowl and the plate)."""
    fr5 = _fr5_base(env)
    if fr5 is not None:
        return [name for name, _, _ in fr5.spec_task.objects]
    return list(_libero_base(env).robosuite_env.obj_of_interest)


def _of_interest(instance: str, interest: list[str]) -> bool:
    # BDDL may name a fixture's region ("flat_stove_1_cook_region"): its fixture is of interest
    return any(o == instance or o.startswith(instance + "_") for o in interest)


def task_regions(env, camera: str = "image", min_pixels: int = 1) -> list[Region]:
    """The regions of ``camera``'s current frame that are irrelevant to the task: every
    visible instance that is neither the robot nor of interest (``object``), and every
    background group (``background``), each with at least ``min_pixels`` pixels; in the order
    of ``instance_labels``' names."""
    labels, names = instance_labels(env, camera)
    robot, interest = robot_instances(env), objects_of_interest(env)
    regions = []
    for i, name in enumerate(names):
        if name in robot or _of_interest(name, interest):
            continue
        mask = labels == i
        if mask.sum() >= min_pixels:
            regions.append(Region(name, "background" if name.startswith(BACKGROUND) else "object", mask))
    return regions


__all__ = ["BACKGROUND", "KINDS", "Region", "instance_labels", "objects_of_interest", "robot_instances", "task_regions"]
