"""Seeded start-state variation for demonstrations: arm-joint noise and object shifts.

A plain ``env.reset(seed=k)`` barely varies some LIBERO scenes (libero_object: ~1 cm), so
demonstrations start from a reset followed by :func:`perturb_start`:

- every arm joint gets ``N(0, joint_noise)`` rad (clipped to its range; redrawn, up to 10
  times, while the robot would touch anything);
- every movable object (with what rests on it: a stack moves as one) is shifted in xy by a
  displacement drawn uniformly from the disc of radius ``object_shift`` m; a draw is kept only
  when the shifted objects penetrate nothing but what they already touched and still stand
  on the same supports (the bodies it touches at its bottom), else it is redrawn
  (up to 10 times) and, failing that, the object stays where it was;
- no-op steps (gripper open) let the scene come to rest before (a LIBERO random reset can
  leave an object in the air that only falls on the first steps) and after the perturbation
  (at least ``settle_steps``, until every object is slower than 1 cm/s, at most 60), and the
  env's step counter restarts at 0 (the perturbation is part of the reset).

All draws come from ``rng``, in a fixed order: the same seed gives the same start.

Example:
    >>> import numpy as np, robustvla.envs as envs
    >>> env = envs.make("libero_object", task=0, render_every=10**6, cameras=("image",))
    >>> _ = env.reset(seed=0)
    >>> info = perturb_start(env, np.random.default_rng(0))
    >>> sorted(info)
    ['joint_delta', 'object_shift', 'settings', 'settle_steps']
"""

from __future__ import annotations

import mujoco
import numpy as np

from robustvla.experts import geometry as G

DEFAULT_JOINT_NOISE = 0.05  # rad, std of the Gaussian added to each arm joint
DEFAULT_OBJECT_SHIFT = 0.02  # m, radius of the uniform xy displacement of each object (the demonstrations' value)
SETTLE_STEPS = 10
MAX_SETTLE_STEPS = 60  # a LIBERO random reset can leave an object in the air (it falls on the first steps)
REST_SPEED = 0.01  # m/s: objects slower than this count as at rest
MAX_TRIES = 10
PENETRATION_TOL = 1e-3  # m: deeper new contacts count as collisions


def _noop():
    return np.array([0, 0, 0, 0, 0, 0, -1], dtype=np.float64)


def _object_speed(env, names: list[str]) -> float:
    """Largest linear speed (m/s) among the free-jointed objects ``names``."""
    rs = env.robosuite_env
    v = [np.linalg.norm(np.asarray(env.sim.data.get_joint_qvel(rs.objects_dict[n].joints[-1]))[:3]) for n in names]
    return float(max(v, default=0.0))


def _settle(env, names: list[str], min_steps: int, max_steps: int) -> int:
    """No-op steps (gripper open) until the objects are at rest (after at least ``min_steps``);
    returns how many were taken."""
    k = 0
    while k < max_steps and (k < min_steps or _object_speed(env, names) > REST_SPEED):
        env.step(_noop())
        k += 1
    return k


def _contact_pairs(env, geoms: np.ndarray, exclude: np.ndarray) -> dict[int, float]:
    """Other geoms touching ``geoms`` (not in ``exclude``) -> deepest penetration (m)."""
    d = env.sim.data._data
    out: dict[int, float] = {}
    gs, ex = set(int(g) for g in geoms), set(int(g) for g in exclude)
    for i in range(d.ncon):
        c = d.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        other = g2 if g1 in gs else g1 if g2 in gs else None
        if other is None or other in ex:
            continue
        out[other] = max(out.get(other, 0.0), -float(c.dist))
    return out


def _supports(env, name: str, geoms: np.ndarray, exclude: np.ndarray) -> frozenset[int]:
    """Top-level bodies that hold object ``name`` up: those it touches (geoms not in
    ``exclude``) at contact points within 1.5 cm of its lowest point."""
    d = env.sim.data._data
    m = env.sim.model._model
    lo = G.object_points(env, name)[:, 2].min()
    gs, ex = set(int(g) for g in geoms), set(int(g) for g in exclude)
    out = set()
    for i in range(d.ncon):
        c = d.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        other = g2 if g1 in gs else g1 if g2 in gs else None
        if other is None or other in ex or c.pos[2] > lo + 0.015:
            continue
        out.add(G.root_body(env, int(m.geom_bodyid[other])))
    return frozenset(out)


def _set_xy(env, name: str, xy: np.ndarray) -> None:
    joint = env.robosuite_env.objects_dict[name].joints[-1]
    q = np.array(env.sim.data.get_joint_qpos(joint))
    q[:2] = xy
    env.sim.data.set_joint_qpos(joint, q)
    env.sim.data.set_joint_qvel(joint, np.zeros(6))


def _get_xy(env, name: str) -> np.ndarray:
    joint = env.robosuite_env.objects_dict[name].joints[-1]
    return np.array(env.sim.data.get_joint_qpos(joint))[:2]


def reset_random(env, seed: int | None):
    """``env.reset(seed=seed)`` (a LIBERO random placement) with objects that start on a fixture
    placed correctly; returns what ``env.reset`` returns.

    LIBERO samples an object that starts on/in a fixture's region at ``fixture pose +
    site_xpos`` and so expects ``site_xpos`` local to the fixture: true on a freshly loaded model
    (fixtures at the origin), not after a soft reset (``hard_reset=False``), where the fixture's
    pose is counted twice (libero_spatial task 7: the bowl meant for the stove lands on the floor,
    at (-0.65, -0.29) instead of (-0.24, -0.14)). Putting the fixtures back at the origin first
    makes the soft reset sample like a hard one (the reset then places them again)."""
    base = getattr(env, "unwrapped", env)
    m = base.sim.model
    for fx in base.robosuite_env.fixtures_dict.values():
        bid = m.body_name2id(fx.root_body)
        m.body_pos[bid] = 0.0
        m.body_quat[bid] = [1.0, 0.0, 0.0, 0.0]
    return env.reset(seed=seed)


def perturb_start(
    env,
    rng: np.random.Generator,
    joint_noise: float = DEFAULT_JOINT_NOISE,
    object_shift: float = DEFAULT_OBJECT_SHIFT,
    settle_steps: int = SETTLE_STEPS,
) -> dict:
    """Perturb the start state after a reset (see the module docstring); returns what was drawn:
    ``joint_delta`` (7,), ``object_shift`` {name: (dx, dy)} (zeros where no draw was kept), and
    the ``settings``."""
    base = getattr(env, "unwrapped", env)
    rs = base.robosuite_env
    sim = base.sim
    m = sim.model._model
    names = sorted(n for n in rs.objects_dict if rs.objects_dict[n].joints)
    settled_before = _settle(base, names, 0, MAX_SETTLE_STEPS)

    # -- objects: group stacks (an object resting on another movable object moves with it)
    geoms = {n: G.collision_geoms(base, n) for n in names}
    root_to_name = {G.root_body(base, int(G.body_id(base, n))): n for n in names}
    support = {n: _supports(base, n, geoms[n], geoms[n]) for n in names}
    parent = {}
    for n in names:
        on = sorted(root_to_name[b] for b in support[n] if b in root_to_name and root_to_name[b] != n)
        parent[n] = on[0] if on else None

    def base_of(n):
        seen = set()
        while parent[n] is not None and n not in seen:
            seen.add(n)
            n = parent[n]
        return n

    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(base_of(n), []).append(n)
    shifts = {n: np.zeros(2) for n in names}
    for root in sorted(groups):
        members = groups[root]
        member_geoms = np.concatenate([geoms[n] for n in members])
        touching = _contact_pairs(base, member_geoms, member_geoms)
        orig = {n: _get_xy(base, n) for n in members}
        for _ in range(MAX_TRIES):
            r = object_shift * np.sqrt(rng.uniform())
            a = rng.uniform(0.0, 2 * np.pi)
            delta = r * np.array([np.cos(a), np.sin(a)])
            for n in members:
                _set_xy(base, n, orig[n] + delta)
            sim.forward()
            new = _contact_pairs(base, member_geoms, member_geoms)
            collide = any(depth > PENETRATION_TOL and g not in touching for g, depth in new.items())
            ok_support = _supports(base, root, geoms[root], member_geoms) == support[root] and bool(support[root])
            if not collide and ok_support:
                for n in members:
                    shifts[n] = delta.copy()
                break
        else:
            for n in members:
                _set_xy(base, n, orig[n])
            sim.forward()

    # -- arm joints
    robot = rs.robots[0]
    qidx = np.asarray(robot._ref_joint_pos_indexes)
    jidx = [m.joint(name).id for name in robot.robot_joints]
    rng_lo, rng_hi = m.jnt_range[jidx, 0], m.jnt_range[jidx, 1]
    q0 = np.array(sim.data.qpos[qidx])
    robot_geoms = np.array([g for g in range(m.ngeom) if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith(("robot0_", "gripper0_"))])
    before = _contact_pairs(base, robot_geoms, robot_geoms)
    joint_delta = np.zeros(len(qidx))
    for _ in range(MAX_TRIES):
        delta = rng.normal(0.0, joint_noise, size=len(qidx))
        sim.data.qpos[qidx] = np.clip(q0 + delta, rng_lo, rng_hi)
        sim.data.qvel[np.asarray(robot._ref_joint_vel_indexes)] = 0.0
        sim.forward()
        new = _contact_pairs(base, robot_geoms, robot_geoms)
        if not any(g not in before for g in new):
            joint_delta = sim.data.qpos[qidx] - q0
            break
    else:
        sim.data.qpos[qidx] = q0
        sim.forward()

    # -- settle, as LiberoEnv.reset does, and restart the step counter
    for r in rs.robots:
        r.controller.update(force=True)
        r.controller.reset_goal()
    settled_after = _settle(base, names, settle_steps, MAX_SETTLE_STEPS)
    base.step_count = 0
    return {
        "joint_delta": joint_delta,
        "object_shift": {n: tuple(float(x) for x in shifts[n]) for n in names},
        "settle_steps": (settled_before, settled_after),
        "settings": {"joint_noise": float(joint_noise), "object_shift": float(object_shift), "settle_steps": int(settle_steps)},
    }
