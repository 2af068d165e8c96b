"""Your own intent estimator in the loop: the robot commits on your probabilities.

    python examples/own_estimator.py

An estimator is any class with ``reset(perception)`` (once per episode: the robot's view, its
cup boxes and positions) and ``step(frame) -> per-cup probabilities`` (each hand frame as it
arrives; each value in [0, 1], their sum at most 1). Here, a deliberately simple one: the
hand's column in the hand camera's depth image, compared with each cup's column in the robot's
image. The same class runs
from the command line too: ``python -m scenarios.pickup --proactive --estimator own_estimator:HandColumn``
with this folder on PYTHONPATH.
"""

import numpy as np

from intent.estimators import Perception
from scenarios.config import PickupConfig
from scenarios.episode import Models, run_episode
from scenarios.pickup import load_trials
from sim.cli import one_thread_per_process

HAND_DEPTH_MM = 80  # the hand: pixels within this of the nearest returns
HAND_OFFSET = 0.15  # the hand ends this share of the image width right of its cup's column (the simulated users)


class HandColumn:
    """The cup whose image column lies nearest where the hand's column points, more sure the
    farther the hand has moved from where it started."""

    modality = "depth"  # the hand frames it reads: uint16 depth in mm

    def reset(self, perception: Perception) -> None:
        boxes = np.asarray(perception.cup_bboxes_px, float)
        width = perception.affordance.shape[1]
        self.cup_columns = (boxes[:, 0] + boxes[:, 2]) / 2 / width  # each cup's column, 0 (left) .. 1
        self.seen = np.array([p is not None for p in perception.cup_positions_m], float)  # cups it can pick
        self.start = None  # the hand's column in the first frame

    def step(self, frame: np.ndarray) -> np.ndarray:
        returns = frame[frame > 0]
        rows, cols = np.nonzero((frame > 0) & (frame < np.percentile(returns, 3) + HAND_DEPTH_MM))
        hand = cols[rows <= np.percentile(rows, 10)].mean() / frame.shape[1]  # the hand's far end, 0 .. 1
        self.start = hand if self.start is None else self.start
        closeness = np.exp(-((self.cup_columns + HAND_OFFSET - hand) / 0.08) ** 2) * self.seen
        sure = min(1.0, abs(hand - self.start) / 0.2)  # 0 at rest .. 1 once the hand has moved a fifth of the image
        even = self.seen / self.seen.sum()
        probs = sure * closeness / max(closeness.sum(), 1e-9) + (1 - sure) * even
        return 0.99 * probs  # (each in [0, 1], their sum at most 1)


def main() -> None:
    one_thread_per_process()  # one torch and one BLAS thread, as the scenario's CLIs run
    cfg = PickupConfig.of(proactive=True, trials=1, affordance="oracle", serial_planning=True)
    trial = load_trials(cfg)[0]  # the first fresh reach of the held-out simulated user
    models = Models(HandColumn, affordance_net=None)  # (oracle affordances: no network to load)
    for mode in ("proactive", "reactive"):  # the robot on HandColumn's estimate, then waiting for the user
        ep = run_episode(trial, 0, mode, cfg, models)
        commit = f", committed at {ep['commit_s']:.2f} s" if ep["commit_s"] is not None else ""
        print(f"{mode}: {'picked' if ep['success'] else 'failed'} cup {ep['target']} in "
              f"{ep['completion_s'] or float('nan'):.2f} s{commit}, {ep['wrong_commits']} wrong commits")


if __name__ == "__main__":
    main()
