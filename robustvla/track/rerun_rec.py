"""Rerun recordings of rollouts, written offline to ``.rrd`` files (view with ``rerun FILE.rrd``).

Entity layout (later issues add to it, keep the names stable):

- ``cameras/<key>/observed``: image as the policy saw it (perturbed);
  ``cameras/<key>/rendered``: clean render
- ``action/policy/<i>``, ``action/executed/<i>``: action time series, one scalar per dimension
- ``world/eef``: end-effector point, ``world/eef_path``: its trajectory so far (3D)
- ``world/objects/<name>``: object positions (3D)
- ``world/scene/...``: the MuJoCo scene in 3D, its geometry once and its body poses per step
  (:meth:`Recording.log_scene`, layout in :mod:`robustvla.track.mujoco_rerun`)
- ``instruction``: the instruction as given (text); ``events``: success/failure events (text log)
- run-time interventions (BYOVLA), per query: ``cameras/<key>/sensitive`` (the regions judged
  sensitive, a segmentation image labelled with their names), ``cameras/<key>/edited`` (the
  frame the policy received, when edited), ``intervention/delta/<region>`` (each region's
  probe score), ``intervention/forward_passes`` and ``intervention/log`` (text)

Time lines: ``step`` (control step) and ``sim_time`` (seconds).

Example:
    >>> import numpy as np, tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "demo.rrd")
    >>> with Recording(path, application_id="robustvla_doctest") as rec:
    ...     rec.set_step(0, sim_time=0.0)
    ...     rec.log_action("executed", np.zeros(7))
    >>> os.path.getsize(path) > 0
    True
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Mapping

import numpy as np
import rerun as rr

from robustvla.track.mujoco_rerun import MujocoScene, model_and_data, render_option, scene_blueprint

ACTION_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "gripper")


class Recording:
    """A Rerun recording stream saved to ``path``; written to a temporary file and moved into
    place on close, so a crash never leaves a truncated ``.rrd`` under the final name.

    ``scene3d``: :meth:`log_scene` logs the env's MuJoCo scene in 3D (off: it does nothing)."""

    def __init__(self, path: str | Path, application_id: str = "robustvla", recording_id: str | None = None, scene3d: bool = True):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        self.stream = rr.RecordingStream(application_id, recording_id=recording_id)
        self.stream.save(str(self._tmp))
        self._eef_path: list[np.ndarray] = []
        self._closed = False
        self.scene3d = bool(scene3d)
        self._scene: MujocoScene | None = None

    # -------------------------------------------------------------- context
    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(keep=exc_type is None)

    def close(self, keep: bool = True) -> None:
        """Flush and move the file into place (``keep=False`` discards it)."""
        if self._closed:
            return
        self._closed = True
        self.stream.flush()
        self.stream.disconnect()
        if keep:
            os.replace(self._tmp, self.path)
        else:
            self._tmp.unlink(missing_ok=True)

    # -------------------------------------------------------------- logging
    def set_step(self, step: int, sim_time: float | None = None) -> None:
        self.stream.set_time("step", sequence=int(step))
        if sim_time is not None:
            self.stream.set_time("sim_time", duration=float(sim_time))

    def log_cameras(self, images: Mapping[str, np.ndarray], kind: str = "observed") -> None:
        """Log uint8 HxWx3 images under ``cameras/<key>/<kind>`` (kind: observed or rendered)."""
        for key, img in images.items():
            self.stream.log(f"cameras/{key}/{kind}", rr.Image(np.asarray(img)))

    def log_action(self, kind: str, action: np.ndarray) -> None:
        """One scalar series per action dimension under ``action/<kind>/<dim name>``."""
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        names = ACTION_NAMES if action.size == len(ACTION_NAMES) else tuple(str(i) for i in range(action.size))
        for name, value in zip(names, action):
            self.stream.log(f"action/{kind}/{name}", rr.Scalars(float(value)))

    def log_eef(self, position: np.ndarray) -> None:
        """End-effector point and the trajectory so far."""
        p = np.asarray(position, dtype=np.float32).reshape(3)
        self._eef_path.append(p)
        self.stream.log("world/eef", rr.Points3D([p], radii=0.01, colors=[[255, 140, 0]]))
        if len(self._eef_path) > 1:
            self.stream.log("world/eef_path", rr.LineStrips3D([np.stack(self._eef_path)], radii=0.003))

    def log_objects(self, positions: Mapping[str, np.ndarray]) -> None:
        for name, pos in positions.items():
            self.stream.log(f"world/objects/{name}", rr.Points3D([np.asarray(pos, dtype=np.float32).reshape(3)], radii=0.02))

    def log_scene(self, env) -> None:
        """The env's MuJoCo scene at the current time: its geometry the first time (and again
        when the env's model is a new one, e.g. a rebuilt distractor scene), then the poses of
        its moving bodies. Does nothing with ``scene3d`` off or for an env that is not a MuJoCo
        scene. Reads the kinematics as they are (computes nothing, so the episode is unchanged)."""
        if not self.scene3d:
            return
        found = model_and_data(env)
        if found is None:
            return
        model, data = found
        if self._scene is None or self._scene.model is not model:
            first = self._scene is None
            self._scene = MujocoScene(self.stream, model, data, option=render_option(env))
            if first:  # the 3D view looks at the scene as the policy's main camera does
                self.stream.send_blueprint(scene_blueprint(self._scene.camera_eye(data, _main_camera(env, model))), make_active=True, make_default=True)
        self._scene.log_state(data)

    def log_instruction(self, text: str) -> None:
        self.stream.log("instruction", rr.TextDocument(text), static=True)

    def log_intervention(self, camera: str, query) -> None:
        """One query of a run-time intervention (a :class:`robustvla.baselines.byovla.Intervention`):
        its sensitive regions, the edited frame, each region's Delta and the forward passes."""
        names = [(i + 1, p.name) for i, p in enumerate(query.probes) if p.sensitive]
        self.stream.log(f"cameras/{camera}/sensitive", rr.AnnotationContext([(0, "none")] + names))
        self.stream.log(f"cameras/{camera}/sensitive", rr.SegmentationImage(np.asarray(query.sensitive_mask, np.uint16)))
        if query.edited is not None:
            self.stream.log(f"cameras/{camera}/edited", rr.Image(np.asarray(query.edited)))
        for p in query.probes:
            self.stream.log(f"intervention/delta/{p.name}", rr.Scalars(float(p.delta)))
        self.stream.log("intervention/forward_passes", rr.Scalars(float(query.forward_passes)))
        lines = [f"{p.name} ({p.kind}) delta={p.delta:.4g}" + (" sensitive" if p.sensitive else "") + (f", {p.recolours} recolour(s) -> {p.final_delta:.4g}" if p.recolours else "") for p in query.probes]
        self.stream.log("intervention/log", rr.TextLog(f"{query.forward_passes} forward passes; " + "; ".join(lines)))

    def log_event(self, text: str, level: str = "INFO") -> None:
        self.stream.log("events", rr.TextLog(text, level=level))


def _main_camera(env, model) -> str | None:
    """The MuJoCo camera behind the env's first observation camera (``pixels/image``), found in
    the ``CAMERAS`` table (lerobot key -> MuJoCo camera) of the env's module; None if unknown."""
    base = getattr(env, "unwrapped", env)
    table = getattr(sys.modules.get(type(base).__module__), "CAMERAS", {})
    keys = tuple(getattr(base, "cameras", ())) or tuple(table)
    name = table.get(keys[0]) if keys else None
    return name if name is not None and mujoco_camera_exists(model, name) else None


def mujoco_camera_exists(model, name: str) -> bool:
    import mujoco  # already imported by the scene logger

    return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) >= 0


def verify_rrd(path: str | Path) -> None:
    """Run ``rerun rrd verify`` on a file; raises ``RuntimeError`` with its output when it fails."""
    exe = Path(sys.executable).with_name("rerun")
    cmd = [str(exe) if exe.exists() else "rerun", "rrd", "verify", str(path)]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"rerun rrd verify failed for {path}:\n{res.stdout}\n{res.stderr}")
