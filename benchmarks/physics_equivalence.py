"""The lean control loop against robosuite's: one control step from many recorded states.

For every task of the chosen suites, a scripted-expert episode (robustvla.experts; seeded smooth
random actions where the expert does not script the task) runs under robosuite's own loop.
At every ``--every``-th step the state is captured, the step's action is run by the lean loop,
the state is restored and the action is run by robosuite's loop
(:func:`robustvla.envs.lean_physics.compare_step`); the episode goes on from robosuite's result.
Every ``--force-every``-th compared state also carries an external end-effector force
(``EndEffectorForce``, ``--force`` N in a seeded random direction) through the step. A state is
a *grasp* state when the expert is in a holding phase (close, lift, carry, lower, release) and
a finger touches something outside the robot.

Reported: states compared (per suite, grasps, forced), the largest qpos / qvel deviation, and
how many steps were identical bit for bit (qpos, qvel, ctrl, solver warm start, OSC goal,
gripper ramp, success flag). Then whole episodes, per suite: the expert's episode under both
loops (qpos at every step, success), and the robosuite episode's actions replayed open-loop
under the lean loop (a saved demo: qpos at every step).

Run from the repository root (10-15 minutes per suite on a loaded 2-core machine)::

    nice -n 10 .venv/bin/python benchmarks/physics_equivalence.py \\
        [--suites libero_spatial libero_object libero_goal] [--tasks 0 1 ...] [--every 1]
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time

import numpy as np

GRASP_PHASES = ("close", "lift", "carry", "lower", "release")
DEFAULT_SUITES = ("libero_spatial", "libero_object", "libero_goal")


def smooth_random_actions(n: int, seed: int) -> np.ndarray:
    """Seeded random actions that wander (a random walk clipped to [-1, 1]; gripper flips now and then)."""
    rng = np.random.default_rng(seed)
    a = np.clip(np.cumsum(rng.normal(0, 0.25, size=(n, 7)), axis=0), -1, 1)
    a[:, 6] = np.where(np.cumsum(rng.random(n) < 0.05) % 2 == 0, -1.0, 1.0)
    return a


def finger_geoms(env) -> np.ndarray:
    robot = env.robosuite_env.robots[0]
    names = [g for k in ("left_finger", "right_finger") for g in robot.gripper.important_geoms[k]]
    return np.array([env.sim.model.geom_name2id(n) for n in names])


def finger_touches(env, fingers: np.ndarray, robot_bodies: set[int]) -> bool:
    """Does a finger geom touch a geom of a body outside the robot?"""
    m, d = env.sim.model._model, env.sim.data._data
    for i in range(d.ncon):
        g1, g2 = d.contact[i].geom1, d.contact[i].geom2
        for a, b in ((g1, g2), (g2, g1)):
            if a in fingers and int(m.geom_bodyid[b]) not in robot_bodies:
                return True
    return False


def robot_body_ids(env) -> set[int]:
    m = env.sim.model._model
    robot = env.robosuite_env.robots[0]
    root = m.body(robot.robot_model.root_body).id
    return {b for b in range(m.nbody) if _descends(m, b, root)}


def _descends(m, body: int, root: int) -> bool:
    while body > 0:
        if body == root:
            return True
        body = int(m.body_parentid[body])
    return body == root


def compare_task(suite: str, task: int, every: int, force_every: int, force: float, seed: int,
                 random_steps: int) -> list[dict]:
    """Compare the loops at the states of one episode of (suite, task); one row per state."""
    import robustvla.envs as envs
    from robustvla.envs.lean_physics import LeanStepper, compare_step
    from robustvla.envs.external_force import EndEffectorForce
    from robustvla.experts import UnsupportedTask, make_expert, supported_tasks

    env = envs.make(suite, task, render_every=10**9, cameras=("image",), physics="robosuite")
    rs = env.robosuite_env
    env.reset(seed=seed, options={"init_state": 0})
    stepper = LeanStepper(rs)
    expert = None
    if supported_tasks(suite).get(task) is None:
        try:
            expert = make_expert(env)
            expert.reset()
        except UnsupportedTask:
            expert = None
    randoms = smooth_random_actions(env.max_episode_steps, seed + 1000 * task) if expert is None else None
    fingers, robot_bodies = finger_geoms(env), robot_body_ids(env)
    push = EndEffectorForce(env)
    rng = np.random.default_rng(seed + task)
    rows, compared = [], 0
    for t in range(env.max_episode_steps if expert is not None else min(random_steps, env.max_episode_steps)):
        action = np.clip(np.asarray(expert.act() if expert is not None else randoms[t], dtype=np.float64), -1, 1)
        if t % every:
            rs.step(action)
        else:
            forced = force_every > 0 and compared % force_every == force_every - 1
            if forced:
                u = rng.normal(size=3)
                push.set(force * u / np.linalg.norm(u))
            grasp = expert is not None and expert.phase in GRASP_PHASES and finger_touches(env, fingers, robot_bodies)
            r = compare_step(rs, stepper, action)
            if forced:
                push.clear()
            rows.append({"suite": suite, "task": task, "step": t, "grasp": grasp, "forced": forced,
                         "expert": expert is not None, **r})
            compared += 1
        if rs._check_success():
            break
    env.close()
    return rows


def first_expert_task(suite: str) -> int:
    from robustvla.experts import supported_tasks

    return min(t for t, why in supported_tasks(suite).items() if why is None)


def whole_episodes(suite: str, task: int, seed: int) -> dict:
    """The expert's episode under both loops, and its robosuite actions replayed under the lean loop."""
    import robustvla.envs as envs
    from robustvla.experts import make_expert

    traces = {}
    for physics in ("robosuite", "lean"):
        env = envs.make(suite, task, render_every=10**9, cameras=("image",), physics=physics)
        env.reset(seed=seed, options={"init_state": 0})
        expert = make_expert(env)
        expert.reset()
        qpos, actions, success = [], [], False
        for _ in range(env.max_episode_steps):
            a = np.asarray(expert.act(), dtype=np.float64)
            _, _, success, _, _ = env.step(a)
            actions.append(a)
            qpos.append(np.array(env.sim.data.qpos))
            if success:
                break
        traces[physics] = {"qpos": np.array(qpos), "actions": np.array(actions), "success": success}
        if physics == "lean":
            # a saved demo: robosuite's episode, actions replayed open-loop under the lean loop
            env.reset(seed=seed, options={"init_state": 0})
            replay = []
            for a in traces["robosuite"]["actions"]:
                env.step(a)
                replay.append(np.array(env.sim.data.qpos))
            traces["replay"] = {"qpos": np.array(replay)}
        env.close()
    ref, lean, replay = traces["robosuite"]["qpos"], traces["lean"]["qpos"], traces["replay"]["qpos"]
    same_len = ref.shape == lean.shape
    return {
        "suite": suite, "task": task, "steps": len(ref), "steps_lean": len(lean),
        "closed_loop_identical": bool(same_len and np.array_equal(ref, lean)),
        "closed_loop_max_dqpos": float(np.abs(ref - lean).max()) if same_len else float("nan"),
        "success": (traces["robosuite"]["success"], traces["lean"]["success"]),
        "replay_identical": bool(np.array_equal(ref, replay)),
        "replay_max_dqpos": float(np.abs(ref - replay).max()),
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--suites", nargs="+", default=list(DEFAULT_SUITES))
    p.add_argument("--tasks", nargs="+", type=int, default=None, help="task ids (default: all of each suite)")
    p.add_argument("--every", type=int, default=1, help="compare at every N-th step of an episode")
    p.add_argument("--force-every", type=int, default=4, help="every N-th compared state carries a force (0: none)")
    p.add_argument("--force", type=float, default=20.0, help="external end-effector force (N)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--random-steps", type=int, default=120, help="episode length where the expert does not script the task")
    p.add_argument("--no-episodes", action="store_true", help="skip the whole-episode checks")
    args = p.parse_args(argv)
    if args.every < 1:
        raise ValueError(f"--every must be >= 1, got {args.every}")

    import robustvla.envs as envs

    t0 = time.perf_counter()
    rows = []
    for suite in args.suites:
        for task in args.tasks if args.tasks is not None else range(envs.num_tasks(suite)):
            rows += compare_task(suite, task, args.every, args.force_every, args.force, args.seed, args.random_steps)
            print(f"  {suite} task {task}: {sum(r['suite'] == suite and r['task'] == task for r in rows)} states",
                  flush=True)
    print(f"\ncommand: {' '.join(shlex.quote(a) for a in [sys.executable, *sys.argv])}")
    print(f"{os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}, {time.perf_counter() - t0:.0f} s")
    print(f"\n{'states':<28}{'n':>6}{'identical':>11}{'max |dqpos|':>14}{'max |dqvel|':>14}")
    groups = [("all", rows)] + [(s, [r for r in rows if r["suite"] == s]) for s in args.suites]
    groups += [("grasp", [r for r in rows if r["grasp"]]), ("forced", [r for r in rows if r["forced"]]),
               ("grasp + forced", [r for r in rows if r["grasp"] and r["forced"]]),
               ("random actions", [r for r in rows if not r["expert"]])]
    for name, g in groups:
        if g:
            print(f"{name:<28}{len(g):>6}{sum(r['identical'] for r in g):>11}"
                  f"{max(r['qpos'] for r in g):>14.3g}{max(r['qvel'] for r in g):>14.3g}")
    diff = sorted({k for r in rows for k in r["different"]})
    print(f"fields that differed anywhere: {diff or 'none'}", flush=True)
    episodes = [] if args.no_episodes else [whole_episodes(s, first_expert_task(s), args.seed) for s in args.suites]
    for e in episodes:
        print(f"whole episode {e['suite']} task {e['task']}: {e['steps']} steps (lean {e['steps_lean']}), "
              f"closed loop identical {e['closed_loop_identical']} (max |dqpos| {e['closed_loop_max_dqpos']:.3g}), "
              f"success robosuite/lean {e['success']}; replay identical {e['replay_identical']} "
              f"(max |dqpos| {e['replay_max_dqpos']:.3g})")
    return {"rows": rows, "episodes": episodes}


if __name__ == "__main__":
    main()
