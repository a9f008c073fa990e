"""Settings of the scripted pick-and-place expert: the gains, tolerances and step limits of its
phases (:class:`robustvla.experts.Expert`).

Lengths are metres of the gripper's grip site (or of the held object, where said), angles
radians, step counts env steps (one :meth:`Expert.act` call each), speeds action units (1.0 =
5 cm per step). The values are the ones the demonstrations were made with: changing one
changes the expert's actions (bump ``EXPERT_VERSION``).

Example:
    >>> from robustvla.experts.config import ExpertConfig
    >>> ExpertConfig().descend_max_steps
    40
    >>> ExpertConfig(descend_max_steps=0)
    Traceback (most recent call last):
    ...
    ValueError: ExpertConfig.descend_max_steps must be > 0, got 0
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass


@dataclass(frozen=True)
class ExpertConfig:
    """Every threshold of the expert's state machine, by phase (see the module docstring for units)."""

    max_attempts: int = 4  # grasp/placement attempts per subgoal before the expert gives up

    # --- servo (all phases): action = gain * error / action scale, clipped to the phase's speed
    kp_pos: float = 2.0  # position gain (error in m)
    kp_rot: float = 1.5  # rotation gain (error in rad)
    fail_backoff: float = 0.03  # m: after a failed grasp or a lost hold, the hand moves up this much (gripper open)

    # --- approach: travel above everything, then hover over the grasp point
    hover: float = 0.05  # m: hover height of the grip site above the object's top
    travel_xy: float = 0.03  # m: farther than this from the grasp point (xy), the hand travels (path clearance, rise first)
    approach_radius: float = 0.07  # m: the open fingers' reach around the grip site, for path clearance
    carry_clearance: float = 0.04  # m: fingertips (approach) / held object's bottom (carry) above obstacles near the path
    rise_first: float = 0.03  # m: a travelling hand this far below the hover height rises before moving over
    approach_progress: float = 0.005  # m: less progress towards the hover point than this counts as no progress
    approach_stall_steps: int = 25  # steps without progress before the grasp is re-planned (out of reach or blocked)
    hover_xy_tolerance: float = 0.012  # m: xy distance to the grasp point that counts as over it
    hover_z_tolerance: float = 0.03  # m: height difference to the hover point that counts as at it
    hover_yaw_tolerance: float = 0.12  # rad: yaw error that counts as aligned
    closed_gap: float = 0.015  # m: finger gap under which closed fingers count as closed (before an inside grasp descends)

    # --- descend: down to the grasp point
    descend_max_steps: int = 40  # steps before a blocked descent re-plans the grasp
    descend_drift_xy: float = 0.03  # m: xy drift from the grasp point that sends the hand back to approach
    descend_slow_xy: float = 0.012  # m: above this xy error the descent goes down in steps ...
    descend_step: float = 0.04  # m: ... of at most this much below the current (or hover) height
    grasp_z_tolerance: float = 0.007  # m: height error at the grasp point that counts as arrived
    grasp_xy_tolerance: float = 0.01  # m: xy error at the grasp point that counts as arrived
    descend_speed: float = 0.6  # action units: speed limit while descending

    # --- close: close the fingers on the object
    close_min_steps: int = 4  # steps of closing before a grip (both fingers touching) counts
    close_max_steps: int = 16  # steps of closing before a missing grip counts as a failed grasp
    close_speed: float = 0.3  # action units: speed limit while closing

    # --- lift, carry, lower: the object is held
    lost_steps: int = 4  # consecutive steps without contact on both fingers that count as a lost grasp
    lift_margin: float = 0.02  # m: the lift ends when the held object's bottom is this close to the carry height
    lift_speed: float = 0.8  # action units: speed limit while lifting
    carry_progress: float = 0.005  # m: less progress towards the target than this counts as no progress
    carry_stall_steps: int = 20  # carry steps without progress before placing short of the target's centre ...
    carry_stall_tolerance: float = 0.045  # m: ... when the held object is this close to it (then its placement tolerance)
    carry_xy_tolerance: float = 0.01  # m: held object's xy error to the target that ends the carry
    lower_drift_xy: float = 0.03  # m: held object's xy error that sends a lowering hand back to carry
    hand_clearance: float = 0.01  # m: the hand stays this far above a container's rim
    lower_stall_window: int = 8  # steps over which the lowering hand must go down ...
    lower_stall_drop: float = 0.005  # m: ... at least this much, or the way down counts as blocked
    lower_stall_min_steps: int = 12  # lower steps before a blocked way down releases the object
    lower_arrive_z: float = 0.006  # m: height above the release height (object's bottom or grip site) that counts as arrived
    release_xy_tolerance: float = 0.015  # m: held object's xy error to the target under which it may be released
    lower_speed: float = 0.5  # action units: speed limit while lowering

    # --- release, retreat: let go, go up, check the subgoal
    release_min_steps: int = 6  # steps of opening before the release may end
    released_gap: float = 0.012  # m: finger gap under which an inside grasp (closing to let go) counts as released
    released_open_fraction: float = 0.7  # fraction of the open gap above which an opening gripper counts as released
    release_speed: float = 0.3  # action units: speed limit while releasing
    retreat_height: float = 0.10  # m: the retreat goes this far above the release height
    retreat_check_height: float = 0.06  # m: above the release height by this much, the subgoal is checked ...
    retreat_check_steps: int = 15  # ... or after this many retreat steps
    retreat_fail_steps: int = 25  # retreat steps after which an unmet subgoal counts as a failed placement

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not value > 0:
                raise ValueError(f"ExpertConfig.{f.name} must be > 0, got {value}")
