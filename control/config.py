"""Settings of the pick executor, one small dataclass per part of the robot's pick: the hand and its
grasp helper, the lift, the regrasp, the motion limits' margins, the clearances, the planning
budget, the grasp search (standard and wide) and the reach path with its straightening.

How each value was chosen, with the figures measured on the way, is in ``docs/CHANGELOG.md``."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class HandConfig:
    """The hey5's guarded close (``control.hand.Hand``) and the contact-gated grasp helper."""

    close_s: float = 0.45  # ramp of the finger references from open to closed
    settle_s: float = 0.1  # fingers keep squeezing before the contact check
    open_s: float = 0.3  # ramp back open (a regrasp)
    finger_squeeze_rad: float = 0.03  # a finger that touches the cup is held this far past where it is
    # a held finger whose contact is gone this long closes on (the part slipped off it)
    finger_reclose_after_s: float = 0.05
    min_finger_contacts: int = 1  # distinct finger links on the right part before the helper engages
    # the hey5 alone does not hold a mug in PyBullet: a palm <-> cup constraint, made only on
    # contact with the right part (docs/control.md)
    grasp_helper: bool = True
    helper_max_force_n: float = 60.0


@dataclass
class LiftConfig:
    """When a lifted cup counts as picked."""

    success_m: float = 0.10  # the cup's bottom must rise at least this much (the hand lifts 0.12 m)
    hold_s: float = 0.5  # held in the air after the lift


@dataclass
class RegraspConfig:
    """A wrap closed without a finger on the body: open, back out, another approach."""

    max_regrasps: int = 1
    exclude_rad: float = 0.35  # approaches this close to a failed one are not retried
    # a wrap whose fingers met the handle and has no other reachable wrap hooks that felt handle
    # (a hidden handle straight behind the cup leaves only wraps that close on it)
    hook_felt_handle: bool = True
    felt_handle_min_reach_m: float = 0.02  # a felt handle's bar at least this far out from the wall (mugs: 2.2-3.2 cm)


@dataclass
class MotionMargins:
    """Ruckig plans the torso and arm at these fractions of their hardware velocity / acceleration
    limits (``control.motion.MotionLimits.from_kinematics``): at the limit itself the PD motors'
    overshoot takes the measured speed past the monitor's 1.05 x the URDF limit."""

    velocity_margin: float = 0.9
    acceleration_margin: float = 0.9


@dataclass
class ClearanceConfig:
    """The smallest clearances a plan keeps from what the robot knows (``control.checker``)."""

    plan_m: float = 0.015  # approach / lift segments and blend previews vs known obstacles (target cup ignored)
    reach_m: float = 0.025  # reach path (start -> pre-grasp): long, fast, tracking error ~5 mm
    target_m: float = 0.01  # reach path vs the target cup itself (the pre-grasp is next to it)


@dataclass
class PlanningBudget:
    """A pick plan gives up after ``max_work_s`` of planning work (as MoveIt's
    allowed_planning_time), counted in this 2-core machine's seconds per collision query and per
    IK iteration rather than in wall time: the same scene then plans the same on any machine and
    under any load."""

    max_work_s: float = 15.0
    query_cost_s: float = 0.29e-3  # fitted to the wall time of pickup plans
    ik_iteration_cost_s: float = 0.13e-3
    max_wall_s: float = 120.0  # safety net only (a very slow machine): far above max_work_s here


@dataclass
class GraspSearchConfig:
    """The standard grasp search (``control.grasp_search``): grasp candidates x base placements."""

    keep_torso: bool = True  # try torso-fixed reaches first (the torso lifts at only 0.07 m/s)
    max_reach_m: float = 1.04  # base centre -> grasp point, horizontal (sampled FK maximum)
    grid_seeds: int = 4  # IK seeds per grid base (the last grasp posture, then the ready postures)
    preferred_grid_bases: int = 6  # base grid size for the preferred grasps before the others are tried
    handle_grid_bases: int = 20  # base placements tried for a handle-grasp (nearest first)
    handle_torso_free_bases: int = 10  # of those, tried again with the torso free (after all with it kept)
    # a hook whose forearm (hand -x) points more than ~117 deg away from the base is not tried there
    # (the wrist would come from beyond the cup)
    handle_min_forearm_cos: float = -0.45
    # the same for a wrap: such wraps have no IK solution, and skipping them saves IK time
    wrap_min_forearm_cos: float = -0.45
    # hooks turned further than this about the vertical are tried only after every placement
    # failed for the others (a much turned hook tends to close on the body)
    handle_late_yaw_offset_rad: float = 1.0
    # a wrap plan whose reach is slow (``ReachConfig.library_rrt_extra_s``) is kept while this many
    # further candidates / placements are tried for a faster one. Not for hooks: whether a hook
    # holds depends on its exact pose, and the first candidate is the one the order prefers
    slow_reach_more_candidates: int = 3


@dataclass
class WideSearchConfig:
    """Where a cup's rest plan fails by its grasp and by the substitute from the standard grid: the
    same search once more over a wider grid along the table's edge (farther to the sides, more
    turned toward the cup), every placement for handles too, torso kept then free, with its own
    planning budget."""

    enabled: bool = True
    lateral_offsets_m: tuple[float, ...] = (0.0, 0.15, -0.15, 0.3, -0.3, 0.45, -0.45, 0.6, -0.6)
    yaw_offsets_rad: tuple[float, ...] = (0.0, -0.5, 0.5, -1.0, 1.0)
    plan_work_s: float = 30.0


@dataclass
class ReachConfig:
    """The reach path start -> pre-grasp (``control.reach``): vias, remembered chains, RRT-Connect,
    blends through the vias."""

    via_raise_m: tuple[float, ...] = (0.10, 0.18)  # raised pre-grasps tried as the one via configuration
    via_library_size: int = 24  # RRT via chains remembered for later plans
    # a reach whose stop-at-every-corner execution takes this much longer than the straight
    # segment counts as slow (GraspSearchConfig.slow_reach_more_candidates)
    library_rrt_extra_s: float = 3.0
    # the via library's lazy search (control.via_search) takes the first clear chain within this
    # of the duration bound of every chain not yet checked (stopping at every corner)
    library_slack_s: float = 0.25
    # RRT-Connect runs only after the grasp search found no candidate a remembered chain reaches:
    # for the first this many of those, in the search's order
    rrt_fallbacks: int = 2
    # one RRT-Connect search gives up after this many clearance queries (its searches asked
    # 3,100-17,200 on the bench's problems; a fallback that long holds the plan past any target)
    rrt_max_queries: int = 4000
    rrt_seed: int = 0
    rrt_iterations: int = 1500
    rrt_resolution: float = 0.1  # RRT tree edges sampled this coarsely; the final path is re-checked finely
    blend_rad: float = 0.5  # pass via configurations without stopping (checked by a preview, else 0)
    # of blend_rad: the blends a via is tried with, largest first (then 0)
    blend_fractions: tuple[float, ...] = (1.0, 0.7, 0.6, 0.45, 0.3)
    blend_check_every: int = 3  # preview ticks between clearance checks where the path leaves the segments

    @property
    def blend_candidates_rad(self) -> tuple[float, ...]:
        """Blends a previewed reach tries, largest first (then 0: stop at every via)."""
        return tuple(f * self.blend_rad for f in self.blend_fractions)


@dataclass
class StraightenConfig:
    """After a reach path is found (any source), each dof that travels more than its start -> goal
    distance (a remembered chain keeps the detours of the scene it was found in) is moved toward
    its monotone profile, the base as one group, while every segment stays clear and the preview
    of the blended execution gets shorter; the faster of the two previewed reaches is used."""

    max_queries: int = 400  # clearance queries at most (0: off)
    fractions: tuple[float, ...] = (1.0, 0.5, 0.25)  # of the way toward the monotone profile
    min_excess: float = 0.05  # rad / m a dof travels beyond |goal - start| to be tried
    # rounds over the dofs (another only after one that changed something); a second round changed
    # no reach of the 9 bench rest plans (issue-33-profile.md)
    passes: int = 1
    # the unchecked previews that rank candidates step this coarsely (1/60 s before: one of the 9
    # bench reaches 0.04 s slower, 10 % less planning CPU)
    preview_dt_s: float = 1.0 / 30.0


@dataclass
class ExecutorConfig:
    """Settings of a pick, grouped by the part of the robot's pick they tune."""

    hand: HandConfig = field(default_factory=HandConfig)
    lift: LiftConfig = field(default_factory=LiftConfig)
    regrasp: RegraspConfig = field(default_factory=RegraspConfig)
    motion: MotionMargins = field(default_factory=MotionMargins)
    clearance: ClearanceConfig = field(default_factory=ClearanceConfig)
    budget: PlanningBudget = field(default_factory=PlanningBudget)
    search: GraspSearchConfig = field(default_factory=GraspSearchConfig)
    wide: WideSearchConfig = field(default_factory=WideSearchConfig)
    reach: ReachConfig = field(default_factory=ReachConfig)
    straighten: StraightenConfig = field(default_factory=StraightenConfig)
    max_phase_s: float = 30.0  # a run (and a reach preview) stops after 3 x this much simulated time
