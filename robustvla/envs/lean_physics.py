"""A lean control loop for LIBERO's robosuite env: robosuite's physics with fewer forwards.

robosuite 1.4's ``MujocoEnv.step`` runs ``control_timestep / model_timestep`` (here 25) physics
substeps per control step. Each substep calls ``mj_forward``, then the OSC controller's
``update()`` calls ``mj_forward`` again on the same state (and rebuilds the full nv x nv mass
matrix, two Jacobians twice, name look-ups), then ``mj_step`` runs a third forward inside;
every robosuite observable is refreshed after every substep.

:class:`LeanStepper` runs the same control step with one forward per substep:

- ``mj_step1`` (position and velocity stages: kinematics, Jacobians, mass matrix,
  ``qfrc_bias``; everything the controller reads), then the controller writes ``ctrl``, then
  ``mj_step2`` (actuation, acceleration, constraint solver, integration). The pair is
  ``mj_step`` split at its control point, so the integrated state is the same, bit for bit; the
  solver's warm start (``qacc_warmstart``) is written only by the integration in either loop.
- The OSC_POSE law of robosuite's ``OperationalSpaceController`` as LIBERO configures it
  (fixed impedance, delta pose goals, position/orientation uncoupled, no interpolator): the
  end-effector Jacobian from ``mj_jacSite`` into preallocated arrays, the arm's block of the
  sparse mass matrix read straight out of ``qM`` (an index map built once with
  ``mj_fullM``), and robosuite's own kernels for the operational-space matrices, the
  orientation error and the nullspace torques, so every floating-point operation is the one
  robosuite does. The goal is still set by robosuite's ``set_goal`` once per control step.
- The Panda gripper's command ramp (``format_action``: +-0.01 per substep towards open or
  closed) and its actuator scaling, as robosuite does them.
- Once per control step: LIBERO's ``_post_action`` (reward, success, its tracked object
  states such as a stove's on/off). robosuite's observables are not refreshed (robustvla's
  env reads its observation from the simulator); they are again after ``set_sim_state``.

External forces set in ``data.xfrc_applied`` before a step act on every substep, as in
robosuite's loop (neither loop clears them).

Example:
    >>> import numpy as np, robustvla.envs as envs
    >>> env = envs.make("libero_spatial", task=0, render_every=10**6, cameras=("image",))
    >>> _ = env.reset(seed=0, options={"init_state": 0})
    >>> rs = env.robosuite_env
    >>> compare_step(rs, LeanStepper(rs), np.array([0.3, -0.2, 0.1, 0.0, 0.1, 0.0, 1.0]))["identical"]
    True
"""

from __future__ import annotations

import mujoco
import numpy as np
from robosuite.controllers.osc import OperationalSpaceController
from robosuite.models.grippers.panda_gripper import PandaGripper
from robosuite.utils.control_utils import nullspace_torques, opspace_matrices, orientation_error
_MAXVAL = 1e10  # MuJoCo's mjMAXVAL: a larger |qpos| or |qvel| is "bad" and resets the data


def _unsupported(rs_env) -> str | None:
    """Why the lean loop cannot reproduce robosuite's step on ``rs_env``, or None."""
    if len(rs_env.robots) != 1:
        return f"{len(rs_env.robots)} robots (one supported)"
    robot = rs_env.robots[0]
    c = robot.controller
    if type(c) is not OperationalSpaceController:
        return f"controller {type(c).__name__} (OperationalSpaceController supported)"
    if c.impedance_mode != "fixed" or not c.use_delta or not c.use_ori or not c.uncoupling:
        return "an OSC other than fixed-impedance delta OSC_POSE with uncoupled position/orientation"
    if c.interpolator_pos is not None or c.interpolator_ori is not None:
        return "an OSC goal interpolator"
    if not robot.has_gripper or type(robot.gripper) is not PandaGripper:
        return f"gripper {type(getattr(robot, 'gripper', None)).__name__} (PandaGripper supported)"
    if rs_env.sim.model._model.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4:
        return "the RK4 integrator (mj_step1/mj_step2 do not split it)"
    return None


class LeanStepper:
    """One robosuite control step with one forward per physics substep (see module docstring).

    ``step(action)`` does what robosuite's ``env.step(action)`` does to the simulator, the
    controller's goal, the gripper's command ramp and LIBERO's tracked object states, and
    returns nothing (no observation dict is built). Unsupported set-ups raise ``ValueError``.
    """

    def __init__(self, rs_env):
        self.rs = rs_env
        self.d = None
        self.rebind()

    def rebind(self) -> None:
        """(Re)read the set-up, model indices and buffers (on a new sim, robot or controller)."""
        why = _unsupported(self.rs)
        if why is not None:
            raise ValueError(f"physics='lean' does not support {why}; use physics='robosuite'")
        rs = self.rs
        sim, robot = rs.sim, rs.robots[0]
        c = robot.controller
        self.robot, self.controller, self.gripper = robot, c, robot.gripper
        self.substeps = int(rs.control_timestep / rs.model_timestep)  # as robosuite's loop
        m, d = sim.model._model, sim.data._data
        self.m, self.d = m, d
        nv = m.nv
        self.site = int(sim.model.site_name2id(c.eef_name))
        self.qpos_idx = np.asarray(c.qpos_index, dtype=np.intp)
        self.dof_idx = np.asarray(c.qvel_index, dtype=np.intp)
        n = len(self.dof_idx)
        # where each entry of the arm's mass-matrix block lives in the sparse qM (1-based: 0 = none)
        full = np.zeros((nv, nv))
        mujoco.mj_fullM(m, full, np.arange(1, m.nM + 1, dtype=np.float64))
        block = full[np.ix_(self.dof_idx, self.dof_idx)].astype(np.intp)
        if (block == 0).any():
            raise ValueError("physics='lean' needs the arm's joints in one kinematic chain (dense mass-matrix block)")
        self.m_map = block - 1
        self.arm_act = np.asarray(robot._ref_joint_actuator_indexes, dtype=np.intp)
        self.torque_low, self.torque_high = robot.torque_limits
        grip = np.array([sim.model.actuator_name2id(a) for a in self.gripper.actuators], dtype=np.intp)
        ctrl_range = sim.model.actuator_ctrlrange[grip]
        self.grip_act = grip
        self.grip_bias = 0.5 * (ctrl_range[:, 1] + ctrl_range[:, 0])
        self.grip_weight = 0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0])
        self.grip_dir = np.array([-1.0, 1.0])  # PandaGripper.format_action: finger 1 opens as finger 2 closes
        self.arm_dim = c.control_dim
        # preallocated controller state (robosuite's ``update()`` fields), in the memory order
        # robosuite's fancy indexing leaves them in (Fortran): BLAS sums in an order that depends
        # on it, and the last bit with it
        self.jacp, self.jacr = np.zeros((3, nv)), np.zeros((3, nv))
        self.J_pos, self.J_ori = np.zeros((3, n), order="F"), np.zeros((3, n), order="F")
        self.J_full = np.zeros((6, n), order="F")
        self.mass = np.zeros((n, n), order="F")
        self.ee_pos_vel, self.ee_ori_vel = np.zeros(3), np.zeros(3)
        self.joint_pos, self.joint_vel, self.bias = np.zeros(n), np.zeros(n), np.zeros(n)

    # ------------------------------------------------------------------ controller
    def _read_state(self) -> None:
        """robosuite ``Controller.update()``: Jacobians, velocities, joints, mass-matrix block."""
        m, d = self.m, self.d
        mujoco.mj_jacSite(m, d, self.jacp, self.jacr, self.site)
        np.dot(self.jacp, d.qvel, out=self.ee_pos_vel)
        np.dot(self.jacr, d.qvel, out=self.ee_ori_vel)
        np.take(self.jacp, self.dof_idx, axis=1, out=self.J_pos)
        np.take(self.jacr, self.dof_idx, axis=1, out=self.J_ori)
        self.J_full[:3] = self.J_pos
        self.J_full[3:] = self.J_ori
        np.take(d.qM, self.m_map.T, out=self.mass.T)
        np.take(d.qpos, self.qpos_idx, out=self.joint_pos)
        np.take(d.qvel, self.dof_idx, out=self.joint_vel)
        np.take(d.qfrc_bias, self.dof_idx, out=self.bias)

    def _set_goal(self, arm_action: np.ndarray) -> None:
        """robosuite's own ``set_goal``, fed the state just read instead of its own update."""
        c, d = self.controller, self.d
        c.ee_pos = np.array(d.site_xpos[self.site])
        c.ee_ori_mat = np.array(d.site_xmat[self.site].reshape(3, 3))
        c.ee_pos_vel, c.ee_ori_vel = self.ee_pos_vel.copy(), self.ee_ori_vel.copy()
        c.joint_pos, c.joint_vel = self.joint_pos.copy(), self.joint_vel.copy()
        c.J_pos, c.J_ori, c.J_full = self.J_pos.copy(), self.J_ori.copy(), self.J_full.copy()
        c.mass_matrix = self.mass.copy()
        c.new_update = False  # set_goal's update() would re-run the forward
        c.set_goal(arm_action)

    def _torques(self, goal_pos: np.ndarray, goal_ori: np.ndarray, kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
        """robosuite ``OperationalSpaceController.run_controller`` (fixed impedance, uncoupled)."""
        d, site = self.d, self.site
        ee_pos = d.site_xpos[site]
        ee_ori = d.site_xmat[site].reshape(3, 3)
        ori_error = orientation_error(goal_ori, ee_ori)
        desired_force = (goal_pos - ee_pos) * kp[0:3] + (-self.ee_pos_vel) * kd[0:3]
        desired_torque = ori_error * kp[3:6] + (-self.ee_ori_vel) * kd[3:6]
        _, lambda_pos, lambda_ori, nullspace = opspace_matrices(self.mass, self.J_full, self.J_pos, self.J_ori)
        wrench = np.concatenate([np.dot(lambda_pos, desired_force), np.dot(lambda_ori, desired_torque)])
        torques = np.dot(self.J_full.T, wrench) + self.bias
        torques += nullspace_torques(self.mass, nullspace, self.controller.initial_joint, self.joint_pos, self.joint_vel)
        return torques

    # ------------------------------------------------------------------ step
    def step(self, action: np.ndarray) -> None:
        """One control step of ``action`` (the robot's full action: arm, then gripper)."""
        rs = self.rs
        robot = rs.robots[0]
        if rs.sim.data._data is not self.d or robot is not self.robot or robot.controller is not self.controller:
            self.rebind()  # robosuite builds a new controller at every reset
        m, d, c = self.m, self.d, self.controller
        if rs.done:
            raise ValueError("executing action in terminated episode")
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.robot.action_dim,):
            raise ValueError(f"expected a {self.robot.action_dim}-d action, got shape {action.shape}")
        rs.timestep += 1
        arm_action, grip_action = action[: self.arm_dim], action[self.arm_dim :]
        grip_step = self.grip_dir * self.gripper.speed * np.sign(grip_action)
        grip = np.asarray(self.gripper.current_action, dtype=np.float64)
        ctrl, qpos, qvel = d.ctrl, d.qpos, d.qvel
        for k in range(self.substeps):
            # a state MuJoCo will reset (mj_checkPos / mj_checkVel): robosuite's order for this
            # substep, so the controller sees the bad state and the reset comes after it
            bad = not (np.abs(qpos).max() <= _MAXVAL and np.abs(qvel).max() <= _MAXVAL)
            if bad:
                mujoco.mj_forward(m, d)
            else:
                mujoco.mj_step1(m, d)
            self._read_state()
            if k == 0:
                self._set_goal(arm_action)
                goal_pos, goal_ori, kp, kd = c.goal_pos, c.goal_ori, c.kp, c.kd
            torques = np.clip(self._torques(goal_pos, goal_ori, kp, kd), self.torque_low, self.torque_high)
            grip = np.clip(grip + grip_step, -1.0, 1.0)
            ctrl[self.arm_act] = torques
            ctrl[self.grip_act] = self.grip_bias + self.grip_weight * grip
            if bad:
                mujoco.mj_step(m, d)
            else:
                mujoco.mj_step2(m, d)
        rs.cur_time += rs.control_timestep
        self.gripper.current_action = grip
        self.robot.torques = torques
        c.torques = torques
        c.new_update = True
        rs._post_action(action)


# ---------------------------------------------------------------------- what a step reads
_STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION  # time, qpos, qvel, act, ctrl, applied forces, warm start...


def capture_state(rs_env) -> dict:
    """Everything a control step reads, for :func:`restore_state`: MuJoCo's integration state
    (which includes ``xfrc_applied`` and the solver warm start ``qacc_warmstart``), the OSC goal,
    the gripper's command ramp and the env's step counters."""
    m, d = rs_env.sim.model._model, rs_env.sim.data._data
    state = np.empty(mujoco.mj_stateSize(m, _STATE_SPEC))
    mujoco.mj_getState(m, d, state, _STATE_SPEC)
    robot = rs_env.robots[0]
    c = robot.controller
    return {
        "mujoco": state,
        "goal_pos": np.array(c.goal_pos),
        "goal_ori": np.array(c.goal_ori),
        "gripper_action": np.array(robot.gripper.current_action),
        "timestep": rs_env.timestep,
        "cur_time": rs_env.cur_time,
    }


def restore_state(rs_env, state: dict) -> None:
    """Put ``rs_env`` back to a :func:`capture_state` snapshot (derived quantities recomputed)."""
    m, d = rs_env.sim.model._model, rs_env.sim.data._data
    mujoco.mj_setState(m, d, state["mujoco"], _STATE_SPEC)
    mujoco.mj_forward(m, d)
    robot = rs_env.robots[0]
    c = robot.controller
    c.goal_pos, c.goal_ori = np.array(state["goal_pos"]), np.array(state["goal_ori"])
    c.new_update = True
    robot.gripper.current_action = np.array(state["gripper_action"])
    rs_env.timestep, rs_env.cur_time = state["timestep"], state["cur_time"]


def _outcome(rs_env) -> dict:
    d, robot = rs_env.sim.data, rs_env.robots[0]
    return {
        "qpos": np.array(d.qpos), "qvel": np.array(d.qvel), "act": np.array(d.act), "ctrl": np.array(d.ctrl),
        "qacc_warmstart": np.array(d.qacc_warmstart), "time": np.array(d.time),
        "gripper_action": np.array(robot.gripper.current_action), "goal_pos": np.array(robot.controller.goal_pos),
        "goal_ori": np.array(robot.controller.goal_ori), "success": np.array(bool(rs_env._check_success())),
        "timestep": np.array(rs_env.timestep),
    }


def compare_step(rs_env, stepper: LeanStepper, action: np.ndarray) -> dict:
    """One control step of ``action`` from the current state under both loops.

    The lean step runs first, the state is restored, then robosuite's ``env.step`` runs (the
    env is left after it). Returns the largest absolute qpos and qvel differences and
    ``identical``: every field of :func:`_outcome` (state, ctrl, warm start, OSC goal, gripper
    ramp, success) equal bit for bit."""
    start = capture_state(rs_env)
    stepper.step(action)
    lean = _outcome(rs_env)
    restore_state(rs_env, start)
    rs_env.step(action)
    ref = _outcome(rs_env)
    return {
        "qpos": float(np.abs(lean["qpos"] - ref["qpos"]).max()),
        "qvel": float(np.abs(lean["qvel"] - ref["qvel"]).max()),
        "identical": all(np.array_equal(lean[k], ref[k]) for k in ref),
        "different": [k for k in ref if not np.array_equal(lean[k], ref[k])],
    }
