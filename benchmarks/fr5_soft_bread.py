"""What a soft bread would cost the FR5 twin: MuJoCo flex against the rigid proxy, per physics step.

The FR5 issue allows a soft bread only if MuJoCo's flex costs less than 1.5x a step here; the
twin uses a rigid proxy (``envs/fr5/objects.py``: a 10 x 3.5 x 4 cm box of 40 g). This measures
the alternative side by side in one run:

- the scripted expert solves task 2 ("place the bread on the plate") from ``reset(seed)`` in the
  rigid twin; every physics substep's actuator commands (``data.ctrl``) are recorded;
- the same command sequence is replayed open-loop, from the same start state, in (a) the rigid
  scene, (b) the scene with the bread as a volumetric flex of the same box, size and mass
  (``flexcomp type="grid" dim="3"``, linear elasticity: ``--young`` Pa, Poisson 0.3), with one
  degree of freedom per node, and (c) the same flex with ``dof="trilinear"`` (8 control nodes);
- time per physics step, median over ``--rounds`` alternated rounds, and the soft/rigid ratio;
  a replay that went unstable (MuJoCo reset the state after a non-finite acceleration) is named
  so, since its time is not a step's;
- per control step (20 Hz): the rigid twin's own ``env.step`` as the cpu evaluation makes the env
  (128 px, lite, fast visuals, both cameras rendered every 5th step), timed on the expert's episode, against that plus ``n_substeps`` times the flex's extra physics time
  per step (an estimate built from the two measured parts: the flex changes nothing else).
  Where the bread ends (its centre's distance from the plate's centre) shows whether the replayed
  grasp still carried it; an open-loop replay in another model need not.

The replays render nothing (a flex is drawn like any geom). Run from the repository root::

    .venv/bin/python benchmarks/fr5_soft_bread.py [--seed 0] [--rounds 3] [--out reports/cpu/fr5_soft_bread.md]

Timings on a shared CPU are noisy: compare rows of one run, with no other job running.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import re
import shlex
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless: the env builds its renderer even when it never renders

BREAD_TASK = 2


def expert_episode(seed: int, record: bool, profile: str = "cpu"):
    """The expert's task-2 episode from ``reset(seed)`` in the rigid twin, made as ``profile``'s
    evaluation makes the env (its env settings, both cameras rendered every ``n_action_steps``-th
    step, when the policy queries): (env, seconds per ``env.step``, start qpos, ``data.ctrl`` per
    physics substep, success). ``record``: record the commands (the timing then includes the
    recording; time with ``record=False``)."""
    import mujoco
    import numpy as np

    from robustvla.envs.fr5.env import FR5Env
    from robustvla.envs.fr5.tasks import MAX_STEPS
    from robustvla.experts.fr5 import make_expert
    from robustvla.profiles import get_profile

    prof = get_profile(profile)
    env = FR5Env(task=BREAD_TASK, render_every=prof.n_action_steps, **prof.env_kwargs())
    env.reset(seed=seed)
    qpos, ctrls, step = env.data.qpos.copy(), [], mujoco.mj_step

    def recording_step(model, data):
        ctrls.append(data.ctrl.copy())
        step(model, data)

    expert, seconds, steps, success = make_expert(env), 0.0, 0, False
    if record:
        mujoco.mj_step = recording_step
    try:
        for _ in range(MAX_STEPS):
            action = expert.act()
            t0 = time.perf_counter()
            _, _, terminated, truncated, info = env.step(action)
            seconds, steps, success = seconds + time.perf_counter() - t0, steps + 1, bool(info["success"])
            if terminated or truncated or success:
                break
    finally:
        mujoco.mj_step = step
    env.close()
    return env, seconds / steps, qpos, np.asarray(ctrls), success


def soft_scene_xml(rigid_xml: str, pos, quat, young: float, trilinear: bool) -> str:
    """The task-2 scene with its rigid bread body replaced by a volumetric flex of the same box."""
    from robustvla.envs.fr5.objects import OBJECTS

    bread = OBJECTS["bread"]
    hx, hy, hz = bread.half
    count = (5, 3, 3)
    spacing = (2 * hx / (count[0] - 1), 2 * hy / (count[1] - 1), 2 * hz / (count[2] - 1))
    centre = (pos[0], pos[1], pos[2] + hz)
    dof = ' dof="trilinear"' if trilinear else ""
    flex = (f'<flexcomp name="bread" type="grid" dim="3" count="{count[0]} {count[1]} {count[2]}" '
            f'spacing="{spacing[0]:.6g} {spacing[1]:.6g} {spacing[2]:.6g}" pos="{centre[0]:.6g} {centre[1]:.6g} {centre[2]:.6g}" '
            f'quat="{quat[0]:.6g} {quat[1]:.6g} {quat[2]:.6g} {quat[3]:.6g}" mass="{bread.mass}" radius="0.002" rgba="0.8 0.58 0.3 1"{dof}>'
            f'<contact condim="4" friction="1 0.005 0.0001" selfcollide="none" contype="1" conaffinity="7"/>'
            f'<elasticity young="{young:g}" poisson="0.3" damping="0.002"/>'
            f'<edge equality="false"/></flexcomp>')
    out, n = re.subn(r'<body name="bread" .*?</body>', flex, rigid_xml, count=1)
    if n != 1:
        raise RuntimeError("the task-2 scene has no rigid bread body to replace")
    return out


UNSTABLE = ("mjWARN_BADQACC", "mjWARN_BADQPOS", "mjWARN_BADQVEL")


def replay(model, start: dict, ctrls) -> tuple[float, object, int]:
    """(seconds per physics step, the final data, how many times MuJoCo reset an unstable state)
    of the recorded commands from the start state (``{joint name: qpos}``)."""
    import mujoco

    data = mujoco.MjData(model)
    for name, q in start.items():
        adr = model.joint(name).qposadr[0]
        data.qpos[adr : adr + len(q)] = q
    mujoco.mj_forward(model, data)
    t0 = time.perf_counter()
    for c in ctrls:
        data.ctrl[:] = c
        mujoco.mj_step(model, data)
    seconds = (time.perf_counter() - t0) / len(ctrls)
    return seconds, data, sum(int(data.warning[getattr(mujoco.mjtWarning, w)].number) for w in UNSTABLE)


def bread_centre(model, data, soft: bool):
    import numpy as np

    if soft:
        import mujoco

        f = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, "bread")
        a, n = model.flex_vertadr[f], model.flex_vertnum[f]
        return data.flexvert_xpos[a : a + n].mean(axis=0)
    from robustvla.envs.fr5.objects import OBJECTS

    return data.body("bread").xpos + np.array([0.0, 0.0, OBJECTS["bread"].half[2]])  # the body frame sits at the base


def main(argv=None) -> int:
    import mujoco
    import numpy as np

    from robustvla.envs.fr5 import model as M
    from robustvla.profiles import get_profile
    from robustvla.track.versions import machine_description

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--young", type=float, default=1e3, help="the flex's Young's modulus, Pa (a soft crumb; the grid flex goes unstable at 3e3 with the twin's 2 ms step)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)

    env, _, qpos, ctrls, success = expert_episode(args.seed, record=True)
    rigid = env.model
    n_substeps = env.n_substeps
    bread_adr = rigid.joint("bread_joint").qposadr[0]
    pos, quat = qpos[bread_adr : bread_adr + 3], qpos[bread_adr + 3 : bread_adr + 7]
    widths = {int(mujoco.mjtJoint.mjJNT_FREE): 7, int(mujoco.mjtJoint.mjJNT_BALL): 4, int(mujoco.mjtJoint.mjJNT_SLIDE): 1, int(mujoco.mjtJoint.mjJNT_HINGE): 1}
    start = {}  # every joint of the rigid scene by name; the soft scenes lack the bread's
    for j in range(rigid.njnt):
        jt = rigid.joint(j)
        start[jt.name] = qpos[jt.qposadr[0] : jt.qposadr[0] + widths[int(jt.type[0])]]
    soft_start = {k: v for k, v in start.items() if k != "bread_joint"}
    rigid_xml = M.scene_xml(BREAD_TASK)
    RIGID = "rigid proxy (the twin)"
    models = {RIGID: (mujoco.MjModel.from_xml_string(rigid_xml), False)}
    for label, tri in (("flex, a node per grid point (5 x 3 x 3)", False), ("flex, trilinear (8 control nodes)", True)):
        models[label] = (mujoco.MjModel.from_xml_string(soft_scene_xml(rigid_xml, pos, quat, args.young, tri)), True)

    times, env_step = {k: [] for k in models}, []
    finals = {}
    for _ in range(args.rounds):  # alternated: a slow moment of the machine hits every variant
        env_step.append(expert_episode(args.seed, record=False)[1])
        for label, (model, soft) in models.items():
            sec, data, resets = replay(model, soft_start if soft else start, ctrls)
            times[label].append(sec)
            finals[label] = (model, data, soft, resets)
    plate = finals[RIGID][1].body("plate").xpos.copy()
    base, env_base = statistics.median(times[RIGID]), statistics.median(env_step)
    rows = []
    for label, ts in times.items():
        model, data, soft, resets = finals[label]
        sec = statistics.median(ts)
        centre = bread_centre(model, data, soft)
        control = env_base + n_substeps * (sec - base)
        rows.append({"label": label, "nv": model.nv, "sec": sec, "ratio": sec / base, "control": control, "control_ratio": control / env_base,
                     "dxy": float(np.linalg.norm(centre[:2] - plate[:2])), "dz": float(centre[2] - plate[2]), "resets": resets})

    cmd = "python benchmarks/fr5_soft_bread.py " + shlex.join(argv if argv is not None else sys.argv[1:])
    lines = ["# FR5 twin: a soft bread (MuJoCo flex) against the rigid proxy", "",
             f"Command (from the repository root): `.venv/bin/{cmd.strip()}`", "",
             f"Machine: {machine_description()}, load {os.getloadavg()[0]:.1f} at the end (other jobs paused), "
             f"MuJoCo {mujoco.__version__}, Python {platform.python_version()}, {dt.datetime.now(dt.timezone.utc):%Y-%m-%dT%H:%M} UTC.", "",
             f"The expert's task-2 episode from `reset(seed={args.seed})` in the rigid twin ({'success' if success else 'no success'}, "
             f"{len(ctrls):,} physics steps of {rigid.opt.timestep * 1000:g} ms, {n_substeps} per control step), replayed open-loop in each scene; "
             f"median of {args.rounds} alternated rounds. Flex: the bread's 10 x 3.5 x 4 cm box, 40 g, Young's modulus {args.young:g} Pa, Poisson 0.3. "
             f"A control step of the rigid twin as the cpu evaluation runs it (`env.step`: IK, {n_substeps} physics steps, both cameras at 128 px, "
             f"lite, fast visuals, rendered every {get_profile('cpu').n_action_steps}th step) took {env_base * 1000:.2f} ms; "
             "a soft one is that plus the flex's extra physics time of its substeps.", "",
             "| bread | degrees of freedom (scene) | ms per physics step | against the rigid proxy | ms per control step | against the rigid proxy | bread centre to plate centre, xy (cm) | bread centre above the plate's base (cm) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        unstable = f" (unstable: {r['resets']} resets)" if r["resets"] else ""
        lines.append(f"| {r['label']}{unstable} | {r['nv']} | {r['sec'] * 1000:.3f} | {r['ratio']:.1f}x | {r['control'] * 1000:.2f} | {r['control_ratio']:.2f}x | "
                     f"{100 * r['dxy']:.1f} | {100 * r['dz']:.1f} |")
    soft_rows = [r for r in rows[1:] if not r["resets"]]
    if soft_rows:
        lo, hi = min(r["control_ratio"] for r in soft_rows), max(r["control_ratio"] for r in soft_rows)
        verdict = ("every stable flex costs less than 1.5x a control step" if hi < 1.5 else
                   "no stable flex stays under 1.5x a control step" if lo >= 1.5 else "only some flex variants stay under 1.5x a control step")
        span = lambda a, b, f: f"{a:{f}}x" if f"{a:{f}}" == f"{b:{f}}" else f"{a:{f}}x to {b:{f}}x"  # noqa: E731
        physics = span(min(r["ratio"] for r in soft_rows), max(r["ratio"] for r in soft_rows), ".1f")
        lines += ["", f"Against the issue's line of 1.5x a step: {verdict} ({span(lo, hi, '.2f')}; per physics step {physics}). "
                  "An unstable replay is left out of this line. The twin keeps its rigid proxy either way: "
                  "its demos, policies and trials were made with it, and a soft bread would change the task they were measured on."]
    else:
        lines += ["", "No flex variant stayed stable at the twin's physics step: the twin keeps its rigid proxy."]
    text = "\n".join(lines) + "\n"
    if args.out:
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
