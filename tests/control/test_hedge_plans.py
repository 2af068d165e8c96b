"""Hedge plans its candidates as its decision needs them (issue 26: hedge's wall went to planning
every cup at its first estimate): the targets are those of the rule that planned every candidate
at once, estimate after estimate, on a fixed scene."""

import numpy as np
import pytest

from control.executor import PickExecutor
from control.perception import estimate_cups
from control.session import PickSession
from control.via_library import ViaLibrary
from sim.scene import SceneConfig, TableScene


class EagerHedge(PickSession):
    """The rule as it was: every candidate's wrap rest plan made at the first call."""

    def set_hedge(self, probabilities):
        if self.goal is not None or self.phase not in ("idle", "hedge"):
            return
        for cup in probabilities:
            if cup not in self._hedge_plans:
                plan = self.goals.rest_plan(cup, "wrap")
                self._hedge_plans[cup] = plan if plan.success else None
        w = {c: p_ for c, p_ in probabilities.items() if self._hedge_plans.get(c) is not None}
        total = sum(w.values())
        if total <= 0:
            return
        best = max(w, key=w.get)
        if self.phase == "hedge" and self._hedge_cup == best:
            return
        plan = self._hedge_plans[best]
        if plan.dofs_via and self.phase == "idle":
            target = plan.dofs_via[0].copy()
        else:
            target = self.traj.position.copy() if self.traj.finished else self.traj.target.copy()
            mean = sum(p_ * self._hedge_plans[c].dofs_pregrasp[:4] for c, p_ in w.items()) / total
            if self.phase == "hedge" and self._hedge_cup is not None and self._hedge_plans[self._hedge_cup].dofs_via:
                return
            target[:4] = mean
        self._set_target(np.clip(target, self.ex.kin.lower, self.ex.kin.upper))
        self._hedge_cup = best
        self.phase = "hedge"


ESTIMATES = [{0: 0.0, 1: 0.0}, {0: 0.45, 1: 0.35}, {0: 0.4, 1: 0.4}, {0: 0.3, 1: 0.55}, {0: 0.5, 1: 0.5},
             {0: 0.7, 1: 0.2}, {0: 0.1, 1: 0.8}]


@pytest.mark.parametrize("seed", [1003])
def test_hedge_targets_are_those_of_planning_every_candidate_at_once(seed):
    runs = {}
    for cls in (PickSession, EagerHedge):
        with TableScene(SceneConfig(n_cups=2)) as scene:
            est = estimate_cups(scene.reset(seed))
            session = cls(PickExecutor(scene, library=ViaLibrary()), est)
            targets = []
            for probs in ESTIMATES:
                session.set_hedge(probs)
                targets.append((session.phase, session._hedge_cup, session.traj.target.copy()))
                for _ in range(36):  # 0.15 s between estimates
                    session.tick()
            runs[cls] = targets, sorted(session._hedge_plans), session.goals.n_plans
    (lazy, lazy_planned, _), (eager, eager_planned, _) = runs[PickSession], runs[EagerHedge]
    for (pa, ca, ta), (pb, cb, tb) in zip(lazy, eager):
        assert (pa, ca) == (pb, cb)
        np.testing.assert_array_equal(ta, tb)
    assert lazy[-1][0] == "hedge" and set(lazy_planned) <= set(eager_planned) == {0, 1}
