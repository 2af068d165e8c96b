"""A planned pick: the grasp, the base placement, the joint configurations and the reach's vias."""

from __future__ import annotations

import dataclasses

import numpy as np

from control.grasps import GraspPlan


@dataclasses.dataclass
class PickPlan:
    """One cup's planned pick; ``success`` False with ``message`` saying why when none was found."""

    success: bool
    message: str
    cup_index: int
    affordance: str
    grasp: GraspPlan | None = None
    base_xyyaw: np.ndarray | None = None
    dofs_pregrasp: np.ndarray | None = None
    dofs_grasp: np.ndarray | None = None
    dofs_lift: np.ndarray | None = None
    ik_iterations: list[int] = dataclasses.field(default_factory=list)
    dofs_via: list[np.ndarray] = dataclasses.field(default_factory=list)  # before the pre-grasp
    # per via: its target is switched to the next one this far (max-abs, rad/m) before reaching it
    blend_rad: tuple[float, ...] = ()
    search: str = "standard"  # "standard" (the base grid), "wide" (control.config.WideSearchConfig), "above" (a wrap entered from above)
    cause: str = ""  # a failure's physical cause (control.grasp_search.CAUSES), "" on success

    def reach_targets(self) -> list[np.ndarray]:
        return [*self.dofs_via, self.dofs_pregrasp]
