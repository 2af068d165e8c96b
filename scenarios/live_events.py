"""An episode's events as text, read off the pick session each control tick.

The same events the video writes (``scenarios.media.VideoWriter``): the first commit, each
re-target, the confirmation's arrival, the hand closing (the grasp), the lift, its end and a
failure. The live page and the Rerun recording show them; :class:`EventTracker` only reads the
session, it never changes it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

# the phases that are events (failed: with the session's message)
PHASE_EVENTS = {"hedge": "hedging toward the likely cups", "close": "grasp: the hand closes",
                "regrasp": "the hand re-opens to regrasp", "lift": "lift", "held": "lift done", "failed": None}


@dataclass
class EventTracker:
    """Call :meth:`update` after each session tick; it returns the events that tick made, each
    ``(t_s, kind, text)`` with kind one of commit, re-target, confirmation, grasp, lift, phase, failed."""

    events: list[tuple[float, str, str]] = field(default_factory=list)
    _goal: tuple | None = None
    _phase: str | None = None
    _confirmed: bool = False

    def update(self, t_s: float, session) -> list[tuple[float, str, str]]:
        new: list[tuple[float, str, str]] = []
        decided = session.decided()  # (a goal is committed to when asked, its plan applied later: control.plan_clock)
        goal, confirmed = decided["goal"], decided["confirmed"]
        if confirmed and not self._confirmed:
            cup, grasp = decided["confirmed_goal"]
            moved = self._goal is not None and goal != self._goal
            new.append((t_s, "confirmation", f"confirmation arrives: cup {cup} ({grasp})" + (", re-target" if moved else "")))
        elif goal is not None and goal != self._goal:
            kind = "commit" if self._goal is None and not confirmed else "re-target"
            new.append((t_s, kind, f"{kind} -> cup {goal[0]} ({goal[1]})"))
        phase = session.phase
        if phase != self._phase and phase in PHASE_EVENTS:
            kind = {"close": "grasp", "lift": "lift", "held": "lift", "failed": "failed"}.get(phase, "phase")
            text = PHASE_EVENTS[phase] or f"failed: {session.message}"[:80]
            new.append((t_s, kind, text))
        self._confirmed, self._goal, self._phase = confirmed, goal, phase
        self.events.extend(new)
        return new
