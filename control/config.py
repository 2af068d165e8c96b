"""Settings of the pick executor: the hand, the grasp helper, the planner's limits and search."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass
class ExecutorConfig:
    """Settings of a pick: hand, grasp helper, planning limits and reach-path search."""

    hand_close_s: float = 0.45  # ramp of the finger references from open to closed
    hand_settle_s: float = 0.1  # fingers keep squeezing before the contact check
    hold_s: float = 0.5  # held in the air after the lift
    lift_success_m: float = 0.10  # the cup's bottom must rise at least this much (hand lift 0.12)
    grasp_helper: bool = True  # contact-gated palm-cup constraint (docs/control.md)
    helper_max_force_n: float = 60.0
    max_regrasps: int = 1  # wrap closed without a finger on the body: open, back out, another approach
    hand_open_s: float = 0.3
    regrasp_exclude_rad: float = 0.35  # approaches this close to a failed one are not retried
    # a wrap whose fingers met the handle and has no other reachable wrap hooks that felt handle
    # (seed 300 trial 3: a hidden handle straight behind the cup, the only reachable wraps close on it)
    regrasp_hook_felt_handle: bool = True
    felt_handle_min_reach_m: float = 0.02  # a felt handle's bar at least this far out from the wall (mugs: 2.2-3.2 cm)
    finger_squeeze_rad: float = 0.03  # a finger that touches the cup is held this far past where it is
    # a held finger whose contact is gone this long closes on (the part slipped off it: seed 300
    # trial 6's hook lost the handle when the ring finger pushed the body, and lifted nothing)
    finger_reclose_after_s: float = 0.05
    min_finger_contacts: int = 1  # distinct finger links on the right part
    clearance_query_m: float = 0.10  # getClosestPoints search radius
    clearance_every: int = 1  # ticks between clearance queries (1 = every tick)
    max_phase_s: float = 30.0
    # Ruckig plans the torso and arm at these fractions of their hardware velocity / acceleration
    # limits (control.motion.MotionLimits.from_kinematics): at the limit itself the PD motors'
    # overshoot took arm_5's measured speed past 1.05 x its URDF limit (issue 26)
    velocity_margin: float = 0.9
    acceleration_margin: float = 0.9
    joint_limit_tol_rad: float = 1e-3  # measured joints may overshoot a limit by this much
    min_plan_clearance_m: float = 0.015  # approach / lift segments vs known obstacles (target cup ignored)
    min_reach_clearance_m: float = 0.025  # reach path (start -> pre-grasp): long, fast, tracking error ~5 mm
    target_clearance_m: float = 0.01  # reach path vs the target cup itself (the pre-grasp is next to it)
    planner_seed: int = 0
    planner_iterations: int = 1500
    # a pick plan gives up after this much planning work (as MoveIt's allowed_planning_time; a
    # hopeless search took up to 175 s), counted in seconds of this 2-core machine's cost per
    # collision query and per IK iteration (least squares over 24 pickup plans: 0.29 ms and
    # 0.13 ms, residual <= 0.8 s) rather than in wall time: the same scene then plans the same
    # on any machine and under any load (with a wall-clock limit, trials whose search needs
    # 11-15 s passed or failed with the load)
    max_plan_work_s: float = 15.0
    plan_query_cost_s: float = 0.29e-3
    plan_ik_iteration_cost_s: float = 0.13e-3
    max_plan_wall_s: float = 120.0  # safety net only (a very slow machine): far above max_plan_work_s here
    grid_seeds: int = 4  # IK seeds per grid base (the last grasp posture, then the ready postures)
    handle_grid_bases: int = 20  # base placements tried for a handle-grasp (nearest first)
    handle_torso_free_bases: int = 10  # of those, tried again with the torso free (after all with it kept)
    # a handle hook whose forearm (hand -x) points more than ~117 deg away from the base is not
    # tried there (the wrist would come from beyond the cup; planned hooks measured >= -0.24)
    handle_min_forearm_cos: float = -0.45
    # the same for a wrap: over 4 crowded 3-cup scenes (seeds 200/300/500, 1750 grasp x base
    # pairs each) no wrap with the forearm below -0.36 had an IK solution, and skipping those
    # below -0.45 saves ~1/3 of the IK time of a wrap search that fails (4.5-6.4 of ~15 s)
    wrap_min_forearm_cos: float = -0.45
    # handle hooks turned further than this about the vertical are tried only after every
    # placement failed for the others (tried among them, a 1.2 rad hook won for seed 1000 and
    # closed on the body, where a less turned hook from a farther placement picks the cup)
    handle_late_yaw_offset_rad: float = 1.0
    preferred_grid_bases: int = 6  # base grid size for the preferred grasps before the others are tried
    # where a cup's rest plan fails by its grasp and by the substitute from the grid above: the same
    # search once more (issue 26), over a wider grid along the table's edge (farther to the sides,
    # more turned toward the cup), every placement for handles too, torso kept then free, with
    # its own planning budget; then the substitute the same way. User-seed 16's trials 13 and 20
    # (every mode failed) found their grasps from placements 0.3-0.6 m to the side of the cup
    wide_search: bool = True
    wide_lateral_offsets_m: tuple[float, ...] = (0.0, 0.15, -0.15, 0.3, -0.3, 0.45, -0.45, 0.6, -0.6)
    wide_yaw_offsets_rad: tuple[float, ...] = (0.0, -0.5, 0.5, -1.0, 1.0)
    wide_plan_work_s: float = 30.0
    keep_torso: bool = True  # try torso-fixed reaches first (the torso lifts at only 0.07 m/s)
    max_reach_m: float = 1.04  # base centre -> grasp point, horizontal (sampled FK maximum)
    via_raise_m: tuple[float, ...] = (0.10, 0.18)  # raised pre-grasps tried as the one via configuration
    via_library_size: int = 24  # RRT via chains remembered for later plans
    # a remembered chain whose stop-at-every-corner execution takes this much longer than the
    # straight segment is raced against a fresh RRT-Connect path (the faster one is used):
    # three held-out trials' best chains took 6-7 s where a new search found 2-4 s
    library_rrt_extra_s: float = 3.0
    # ... and a wrap plan whose reach is still that slow is kept while this many further grasp
    # candidates / placements are tried for a faster one (two of those trials: 6-7 s -> 2-3 s).
    # Not for handle hooks: whether a hook holds depends on its exact pose, and the first
    # candidate is the one the order prefers (bench seed 1016: a faster later hook caught nothing)
    slow_reach_more_candidates: int = 3
    rrt_resolution: float = 0.1  # RRT tree edges sampled this coarsely; the final path is re-checked finely
    blend_rad: float = 0.5  # pass via configurations without stopping (checked by a preview, else 0)
    blend_check_every: int = 3  # preview ticks between clearance checks where the path leaves the segments
    # after a reach path is found (any source): each dof that travels more than its start->goal
    # distance -- a remembered chain keeps the detours of the scene it was found in (seed 100
    # trial 3: the wrist went 2.1 rad up and 2 rad down again) -- is moved toward its monotone
    # profile (fully, half, a quarter of the way), the base as one group, one at a time, while
    # every segment stays clear and the (unchecked) preview of the blended execution gets
    # shorter; at most this many clearance queries (0: off). The faster of the two previewed
    # reaches is used. Held-out rest plans (benchmarks.bench_reach): 3.07 -> 2.63 s mean (2.60 s
    # with the finer blend_fractions below).
    straighten_max_queries: int = 400
    straighten_fractions: tuple[float, ...] = (1.0, 0.5, 0.25)
    straighten_min_excess: float = 0.05  # rad / m a dof travels beyond |goal - start| to be tried
    straighten_passes: int = 2  # rounds over the dofs (another only after one that changed something)
    straighten_preview_dt_s: float = 1.0 / 60.0  # the unchecked previews that rank candidates step this coarsely

    # of blend_rad: the blends a via is tried with, largest first (then 0): 0.5, 0.35, 0.3, 0.225,
    # 0.15 rad. Was (1, 0.6, 0.3): a corner that failed 0.3 rad was cut to 0.15 where 0.225
    # passes (the old steps are kept: with only 0.5/0.35/0.225/0.1, two held-out reaches got
    # 0.03-0.05 s slower)
    blend_fractions: tuple[float, ...] = (1.0, 0.7, 0.6, 0.45, 0.3)

    @property
    def blend_candidates_rad(self) -> tuple[float, ...]:
        """Blends a previewed reach tries, largest first (then 0: stop at every via)."""
        return tuple(f * self.blend_rad for f in self.blend_fractions)
