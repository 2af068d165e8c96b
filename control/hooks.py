"""Public hooks for counting the planner's work (benchmarks observe; nothing is patched).

A :class:`PlanningHooks` given to :class:`control.executor.PickExecutor` (and through
``scenarios.pickup.run_episode``) is told of every grasp search and reach polish
(:class:`PlanRecord`), every IK solve that was computed (not remembered) and every collision
query, each with its answer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class PlanRecord:
    """One grasp search (``stage`` "plan") or a later polish of its reach ("polish")."""

    stage: str
    cup: int
    affordance: str
    from_standstill: bool
    success: bool
    message: str
    ik_calls: int
    ik_iterations: int
    collision_queries: int
    wall_s: float
    plan_id: int  # id() of the PickPlan, so a polish can be matched to its plan


@dataclass
class PlanningHooks:
    plans: list[Callable[[PlanRecord], None]] = field(default_factory=list)
    # (kinematics, target SE3, dofs_init, keyword arguments, IKResult) per computed solve
    ik_solves: list[Callable] = field(default_factory=list)
    # (checker, dofs, query_m, with_target, answer) per clearance query
    clearance_queries: list[Callable] = field(default_factory=list)

    def plan_done(self, record: PlanRecord) -> None:
        for observe in self.plans:
            observe(record)
