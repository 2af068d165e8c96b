"""Select gaze-fusion's weights and its gaze filter's settings on simulated users.

    python -m intent.gaze_calibrate --data DIR --out checkpoints/gaze-fusion
        [--hand fusion] [--hand-checkpoint checkpoints/fusion] [--hand-cache FILE.npz]

On recordings of people drawn from the population prior (``sim.record --population``, with gaze),
never on a user that is reported as unseen:
1. the hand estimator's probabilities after frames 1..15 of every trial (once);
2. for every gaze filter setting of ``FILTER_GRID``, the gaze estimator's (``intent.gaze``);
3. for every gaze weight of ``WEIGHT_GRID`` (the hand's weight 1: only the ratio matters up to the
   fused distribution's sharpness), gaze-fusion's probabilities (``intent.gaze_fusion``);
4. of the pairs that keep the hand's veto (``keeps_hand_veto``: after the target held 0.5 s, a
   look-ahead fixation of 0.45 s on a distractor -- the prior's longest -- does not take the fused
   probability of that distractor above ``th_target`` 0.6 while the hand gives the target 0.8: the
   issue's look-ahead rule), the one with the highest mean f-value (th 0.6) over frames 2..12; ties:
   the higher mean log-probability of the target.
The folder gets ``config.json``: the weights, the filter, the hand estimator, the data (seed and
recorder flags), this command and the metrics.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from intent.data import dataset_info
from intent.evaluate_estimator import load_recordings, run_trial, score, trial_row
from intent.fusion import FLOOR, fuse
from intent.gaze import GazeEstimator, GazeFilterConfig, GazeGoalFilter
from intent.gaze_fusion import HAND_ESTIMATORS, GazeFusionConfig, save_gaze_fusion_config
from intent.scoring import TABLE_FRAMES
from sim.cli import OneLineArgumentParser, fail
from sim.recording import GazeTrack

PROG = "python -m intent.gaze_calibrate"
N_FRAMES = 15
TH_TARGET = 0.6
VETO_HAND_P = 0.8  # the hand's probability of the target that a look-ahead fixation alone must not overturn
LOOK_AHEAD_TARGET_S = 0.5  # the target fixation before the look-ahead (its lead over reach onset, docs/user-model.md)
LOOK_AHEAD_S = 0.45  # the look-ahead fixation: the prior's longest mean fixation (fixation_s 0.25-0.45 s)
FILTER_GRID = [dict(switch_rate_hz=h, dwell_tau_s=tau, lapse=lapse)
               for h, tau, lapse in itertools.product((0.25, 0.5, 1.0, 2.0), (0.1, 0.2, 0.3, 0.4, 0.5), (0.05, 0.1, 0.2, 0.3))]
WEIGHT_GRID = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0)


def look_ahead_samples(t_target_s: float = LOOK_AHEAD_TARGET_S, look_s: float = LOOK_AHEAD_S,
                       rate_hz: float = 120.0) -> tuple[np.ndarray, np.ndarray]:
    """A tracker's samples (times, cup looked at) of the issue's look-ahead: the target (cup 1) held
    ``t_target_s``, then one fixation of ``look_s`` on a distractor (cup 0); every sample valid."""
    t = np.arange(0.0, t_target_s + look_s, 1.0 / rate_hz)
    return t, np.where(t < t_target_s, 1, 0)


def keeps_hand_veto(gaze_filter: GazeFilterConfig, hand_weight: float, gaze_weight: float) -> bool:
    """With 2 and with 3 cups side by side (10 deg apart): the look-ahead of ``look_ahead_samples`` on
    cup 0 while the hand gives the target (cup 1) VETO_HAND_P: the fused probability of cup 0 stays at or
    below TH_TARGET after every sample of the look-ahead."""
    K = np.array([[145.0, 0, 79.5], [0, 145.0, 59.5], [0, 0, 1]])  # the robot camera's (160 x 120)
    t, on = look_ahead_samples()
    for n in (2, 3):
        boxes = np.array([[20 + 26 * i, 40, 40 + 26 * i, 70] for i in range(n)])
        centres = np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2], 1)
        filt = GazeGoalFilter(gaze_filter, boxes, list(range(n)), K)
        p_hand = np.full(n, (1 - VETO_HAND_P) / (n - 1))
        p_hand[1] = VETO_HAND_P
        held = int(np.argmax(on == 0))  # the first sample of the look-ahead
        filt.update(GazeTrack(t[:held], centres[on[:held]], np.ones(held, bool)))
        for i in range(held, len(t)):  # after each sample of the look-ahead
            filt.update(GazeTrack(t[i:i + 1], centres[on[i:i + 1]], np.ones(1, bool)))
            if fuse(p_hand, filt.probabilities(n), hand_weight, gaze_weight)[0] > TH_TARGET:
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


def shortlist(table: list[dict], n: int = 10) -> list[dict]:
    """The ``n`` best candidates that keep the hand's veto and the ``n`` best of all (what the veto costs)."""
    ranked = sorted(table, key=lambda r: -r["mean_f_th0.6_frames_2_12"])
    keep = [r for r in ranked if r["keeps_hand_veto"]][:n]
    return keep + [r for r in ranked[:n] if r not in keep]


def parse_args(argv=None) -> argparse.Namespace:
    p = OneLineArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="recordings of simulated people with gaze (sim.record --population)")
    p.add_argument("--out", required=True, help="the gaze-fusion folder to write")
    p.add_argument("--hand", default="fusion", choices=HAND_ESTIMATORS, help="the hand estimator fused with the gaze")
    p.add_argument("--hand-checkpoint", default="checkpoints/fusion",
                   help="its folder (the IEN's for ien; motion's or fusion's)")
    p.add_argument("--hand-cache", default="", metavar="FILE.npz",
                   help="the hand estimator's probabilities on --data: read from here if made for these trials, "
                        "else computed and written here (the hand is most of the time)")
    return p.parse_args(argv)


def hand_probabilities(trials: list[dict], args: argparse.Namespace) -> list[np.ndarray]:
    """The hand estimator's (N_FRAMES, N) per trial; with ``--hand-cache`` read from there when it holds
    these trials (file name -> array, checked), else computed and written there."""
    from intent.estimators import make_estimator

    cache = Path(args.hand_cache) if args.hand_cache else None
    if cache is not None and cache.is_file():
        with np.load(cache, allow_pickle=False) as z:
            if sorted(z.files) != sorted(t["name"] for t in trials):
                raise ValueError(f"--hand-cache {cache}: made for other trials than --data {args.data}")
            probs = [np.asarray(z[t["name"]], float) for t in trials]
        if any(p.shape != (N_FRAMES, len(t["cup_bboxes_px"])) or not np.isfinite(p).all() for p, t in zip(probs, trials)):
            raise ValueError(f"--hand-cache {cache}: an entry is not ({N_FRAMES}, cups) finite probabilities")
        return probs
    hand = (make_estimator("ien", checkpoint=args.hand_checkpoint) if args.hand == "ien"
            else make_estimator(args.hand, motion_checkpoint=args.hand_checkpoint))
    probs = [run_trial(hand, t, t["affordance"], t["cup_bboxes_px"], i, N_FRAMES) for i, t in enumerate(trials)]
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache, **{t["name"]: p for t, p in zip(trials, probs)})
    return probs


def run(args: argparse.Namespace) -> dict:
    trials = load_recordings(args.data)
    no_gaze = [t["name"] for t in trials if t.get("gaze") is None]
    if not trials or no_gaze:
        raise ValueError(f"--data {args.data}: " + (f"{no_gaze[0]} has no gaze" if no_gaze else "no trials"))
    p_hand = hand_probabilities(trials, args)
    chosen, metrics, table = select(trials, p_hand)
    if chosen is None:
        raise ValueError("no candidate keeps the hand's veto")
    chosen = replace(chosen, hand_estimator=args.hand, hand_checkpoint=args.hand_checkpoint)
    hand_f = fused_metrics(trials, p_hand, p_hand, [np.zeros(N_FRAMES, bool)] * len(trials), 1.0, 0.0)["f"]
    record = {"data": dataset_info(args.data), "command": f"{PROG} --data {args.data} --out {args.out} --hand {args.hand} "
              f"--hand-checkpoint {args.hand_checkpoint}",
              "selection": "highest mean f (th 0.6) over frames 2..12 among the candidates that keep the hand's veto "
                           f"(a look-ahead of {LOOK_AHEAD_S} s on a distractor after the target held {LOOK_AHEAD_TARGET_S} s "
                           f"does not overturn the hand's {VETO_HAND_P} for the target)",
              "metrics": {"f_th0.6": {str(k): round(metrics["f"][k - 1], 4) for k in TABLE_FRAMES},
                          "hand_f_th0.6": {str(k): round(hand_f[k - 1], 4) for k in TABLE_FRAMES},
                          "mean_log_p_target": round(metrics["log_p_target"], 4)},
              "n_candidates": len(table), "candidates": shortlist(table)}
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
