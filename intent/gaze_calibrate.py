"""Select gaze-fusion's weights and its gaze filter's settings on simulated users.

    python -m intent.gaze_calibrate --data DIR --out checkpoints/gaze-fusion
        [--hand fusion] [--hand-checkpoint checkpoints/fusion]

On recordings of people drawn from the population prior (``sim.record --population``, with gaze),
never on a user that is reported as unseen:
1. the hand estimator's probabilities after frames 1..15 of every trial (once);
2. for every gaze filter setting of ``FILTER_GRID``, the gaze estimator's (``intent.gaze``);
3. for every gaze weight of ``WEIGHT_GRID`` (the hand's weight 1: only the ratio matters up to the
   fused distribution's sharpness), gaze-fusion's probabilities (``intent.gaze_fusion``);
4. of the pairs that keep the hand's veto (``keeps_hand_veto``: a fixation on a distractor, however
   long, does not take the fused probability of that distractor above ``th_target`` 0.6 while the
   hand gives the other cup 0.8 -- the issue's look-ahead rule), the one with the highest mean
   f-value (th 0.6) over frames 2..12; ties: the higher mean log-probability of the target.
The folder gets ``config.json``: the weights, the filter, the hand estimator, the data (seed and
recorder flags), this command and the metrics.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from dataclasses import replace

import numpy as np

from intent.data import dataset_info
from intent.evaluate_estimator import load_recordings, run_trial, score, trial_row
from intent.fusion import FLOOR, fuse
from intent.gaze import GazeEstimator, GazeFilterConfig
from intent.gaze_fusion import HAND_ESTIMATORS, GazeFusionConfig, save_gaze_fusion_config
from intent.scoring import TABLE_FRAMES
from sim.cli import OneLineArgumentParser, fail

PROG = "python -m intent.gaze_calibrate"
N_FRAMES = 15
TH_TARGET = 0.6
VETO_HAND_P = 0.8  # the hand's probability of the other cup that a gaze fixation alone must not overturn
FILTER_GRID = [dict(switch_rate_hz=h, dwell_tau_s=tau, lapse=lapse)
               for h, tau, lapse in itertools.product((1.0, 2.0, 4.0), (0.1, 0.2), (0.1, 0.2, 0.3, 0.4))]
WEIGHT_GRID = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0)


def keeps_hand_veto(gaze_filter: GazeFilterConfig, hand_weight: float, gaze_weight: float) -> bool:
    """With 2 and with 3 cups: the gaze filter sure of cup 0 (its output's most), the hand giving cup 1
    VETO_HAND_P (the rest shared): the fused probability of cup 0 stays at or below TH_TARGET."""
    for n in (2, 3):
        lapse = gaze_filter.lapse / n
        p_gaze = np.array([1 - gaze_filter.lapse + lapse] + [lapse] * (n - 1))
        p_hand = np.array([(1 - VETO_HAND_P) / (n - 1), VETO_HAND_P] + [(1 - VETO_HAND_P) / (n - 1)] * (n - 2))
        if fuse(p_hand, p_gaze, hand_weight, gaze_weight)[0] > TH_TARGET:
            return False
    return True


def gaze_probabilities(trials: list[dict], gaze_filter: GazeFilterConfig) -> tuple[list, list]:
    """Per trial (N_FRAMES, N) the gaze estimator's probabilities and (N_FRAMES,) whether it had a valid sample."""
    probs, evidence = [], []
    for i, trial in enumerate(trials):
        est = GazeEstimator(gaze_filter)
        seen = []
        probs.append(run_trial(_Watch(est, seen), trial, trial["affordance"], trial["cup_bboxes_px"], i, N_FRAMES))
        evidence.append(np.array((seen + seen[-1:] * N_FRAMES)[:N_FRAMES]))
    return probs, evidence


class _Watch:
    """The gaze estimator, noting after each step whether it has read a valid sample."""

    reads_gaze = True

    def __init__(self, inner: GazeEstimator, seen: list):
        self.inner, self.seen = inner, seen

    def reset(self, perception) -> None:
        self.inner.reset(perception)

    def step(self, frame, gaze=None):
        p = self.inner.step(frame, gaze=gaze)
        self.seen.append(self.inner.has_evidence)
        return p


def fused_metrics(trials, p_hand, p_gaze, evidence, hand_weight: float, gaze_weight: float) -> dict:
    """gaze-fusion's f (th 0.6) per frame and its mean log-probability of the target, as the estimator would give."""
    rows, logp = [], []
    for trial, ph, pg, ev in zip(trials, p_hand, p_gaze, evidence):
        p = np.where(ev[:, None], fuse(ph, pg, hand_weight, gaze_weight), ph)
        rows.append(trial_row(trial, p, np.arange(p.shape[1])))
        logp.append(np.log(np.maximum(p[:, int(trial["target_index"])], FLOOR)).mean())
    return {"f": score(rows, trials, N_FRAMES)["th_target"][f"{TH_TARGET}"]["f"], "log_p_target": float(np.mean(logp))}


def select(trials, p_hand, hand_weight: float = 1.0) -> tuple[GazeFusionConfig | None, dict, list]:
    """The best (filter, weight) pair by the module doc's rule; its metrics; every candidate's."""
    best, best_key, table = None, None, []
    for settings in FILTER_GRID:
        gaze_filter = replace(GazeFilterConfig(), **settings)
        p_gaze, evidence = gaze_probabilities(trials, gaze_filter)
        for w in WEIGHT_GRID:
            m = fused_metrics(trials, p_hand, p_gaze, evidence, hand_weight, w)
            mean_f = float(np.mean([m["f"][k - 1] for k in TABLE_FRAMES]))
            veto = keeps_hand_veto(gaze_filter, hand_weight, w)
            table.append({**settings, "gaze_weight": w, "mean_f_th0.6_frames_2_12": round(mean_f, 4),
                          "keeps_hand_veto": veto})
            key = (mean_f, m["log_p_target"])
            if veto and (best_key is None or key > best_key):
                best, best_key = (gaze_filter, w, m), key
    if best is None:
        return None, {}, table
    gaze_filter, w, m = best
    return GazeFusionConfig("", "", hand_weight, w, gaze_filter), m, table


def parse_args(argv=None) -> argparse.Namespace:
    p = OneLineArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="recordings of simulated people with gaze (sim.record --population)")
    p.add_argument("--out", required=True, help="the gaze-fusion folder to write")
    p.add_argument("--hand", default="fusion", choices=HAND_ESTIMATORS, help="the hand estimator fused with the gaze")
    p.add_argument("--hand-checkpoint", default="checkpoints/fusion",
                   help="its folder (the IEN's for ien; motion's or fusion's)")
    return p.parse_args(argv)


def run(args: argparse.Namespace) -> dict:
    from intent.estimators import make_estimator

    trials = load_recordings(args.data)
    no_gaze = [t["name"] for t in trials if t.get("gaze") is None]
    if not trials or no_gaze:
        raise ValueError(f"--data {args.data}: " + (f"{no_gaze[0]} has no gaze" if no_gaze else "no trials"))
    hand = (make_estimator("ien", checkpoint=args.hand_checkpoint) if args.hand == "ien"
            else make_estimator(args.hand, motion_checkpoint=args.hand_checkpoint))
    p_hand = [run_trial(hand, t, t["affordance"], t["cup_bboxes_px"], i, N_FRAMES) for i, t in enumerate(trials)]
    chosen, metrics, table = select(trials, p_hand)
    if chosen is None:
        raise ValueError("no candidate keeps the hand's veto")
    chosen = replace(chosen, hand_estimator=args.hand, hand_checkpoint=args.hand_checkpoint)
    hand_f = fused_metrics(trials, p_hand, p_hand, [np.zeros(N_FRAMES, bool)] * len(trials), 1.0, 0.0)["f"]
    record = {"data": dataset_info(args.data), "command": f"{PROG} --data {args.data} --out {args.out} --hand {args.hand} "
              f"--hand-checkpoint {args.hand_checkpoint}",
              "selection": "highest mean f (th 0.6) over frames 2..12 among the candidates that keep the hand's veto "
                           f"(a gaze fixation alone does not overturn the hand's {VETO_HAND_P} for another cup)",
              "metrics": {"f_th0.6": {str(k): round(metrics["f"][k - 1], 4) for k in TABLE_FRAMES},
                          "hand_f_th0.6": {str(k): round(hand_f[k - 1], 4) for k in TABLE_FRAMES},
                          "mean_log_p_target": round(metrics["log_p_target"], 4)},
              "candidates": table}
    save_gaze_fusion_config(args.out, chosen, **record)
    return record


def main(argv=None) -> None:
    args = parse_args(argv)
    try:
        record = run(args)
    except (OSError, ValueError) as e:
        raise SystemExit(fail(PROG, e)) from None
    f = record["metrics"]
    print(f"gaze-fusion f (th 0.6) at frames 2..12: {' '.join(f'{v:.3f}' for v in f['f_th0.6'].values())} "
          f"(hand alone {' '.join(f'{v:.3f}' for v in f['hand_f_th0.6'].values())}) -> {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
