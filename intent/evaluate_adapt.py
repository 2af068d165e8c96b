"""The operator-adaptation protocol of ``python -m intent.evaluate --adapt-first K``.

The data folder is one operator's trials in file-name order. Each of the first K trials is
evaluated with the IEN as adapted so far, then learnt from (``intent.adapt.OperatorAdapter``:
the confirmed cup is the trial's target); the remaining trials are the test, evaluated once
with the IEN adapted on all K. Reported: the paper's f / precision / recall at frames 1..15 on
the test trials (the keys of the plain evaluation), the same on the K adaptation trials as each
was met (``adaptation.online``), and a learning curve: f (th 0.6) at frame 8 on the test trials
after 0, 5, 10, 20, 40, ... adaptation reaches and after all K, of the IEN acted on
(``f_frame8``: adapted or shipped, ``intent.adapt`` selection) and of the adapted IEN itself
(``f_frame8_adapted``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from intent.adapt import AdaptationError, AdaptConfig, OperatorAdapter, Reach
from intent.data import Trial
from intent.scoring import TH_TARGETS, affordance_scene, curves, evaluate_model, match_boxes

CURVE_FRAME = 8


def operator_of(trials: list[Trial]) -> str:
    """The one operator (the recordings' user) of a folder; AdaptationError if it mixes several."""
    return single_operator([t.user_style for t in trials])


def single_operator(user_styles: list[dict]) -> str:
    """The one operator of these trials' ``user_style``s; AdaptationError if there are several."""
    names = sorted({str(style.get("name", "?")) for style in user_styles})
    if len(names) != 1:
        shown = ", ".join(names[:4]) + (", ..." if len(names) > 4 else "")
        raise AdaptationError(f"the data folder mixes {len(names)} operators ({shown}): --adapt-first "
                              "adapts to one operator, give one operator's trials")
    return names[0]


def curve_points(k: int) -> list[int]:
    """0, 5, 10, 20, 40, ... up to k, and k."""
    points, n = [0], 5
    while n < k:
        points.append(n)
        n *= 2
    return sorted(set(points + [k]))


def confirmed_reach(trial: Trial, labels: np.ndarray, boxes: np.ndarray, to_gt: np.ndarray) -> Reach | None:
    """The reach as the robot would learn it: its scene as the IEN saw it, the confirmed cup as
    that scene's box (None when no box is the target: nothing was confirmed there)."""
    rows = np.flatnonzero(np.asarray(to_gt) == trial.target_index)
    if not len(rows):
        return None
    return Reach(hand=trial.hand, hand_mask=trial.hand_mask, affordance=labels, cup_bboxes_px=boxes,
                 target_index=int(rows[0]))


def evaluate_adaptive(checkpoint: Path, trials: list[Trial], adapt_first: int, *, affordance: str = "oracle",
                      aff_net=None, baseline=None, state: Path | None = None,
                      config: AdaptConfig | None = None) -> tuple[dict, OperatorAdapter]:
    """The protocol above -> (result dict as ``evaluate_model``'s + ``adaptation``, the adapter)."""
    if adapt_first >= len(trials):
        raise AdaptationError(f"--adapt-first {adapt_first} leaves no test trial: the folder has "
                              f"{len(trials)} trial(s)")
    operator = operator_of(trials)
    if state is not None:
        adapter = OperatorAdapter.load_state(state, checkpoint)
        if adapter.operator not in (None, operator):
            raise AdaptationError(f"adaptation state {state} belongs to operator {adapter.operator!r}, "
                                  f"these trials to {operator!r}")
    else:
        adapter = OperatorAdapter.from_pretrained(checkpoint, config, operator)
    adapt, test = trials[:adapt_first], trials[adapt_first:]
    points = set(curve_points(adapt_first))
    curve, online_rows, update_s, update_cpu_s, skipped = [], [], [], [], 0

    def f8(model, scored: dict | None = None) -> float:
        scored = scored or evaluate_model(model, test, affordance, aff_net)
        return float(scored["th_target"]["0.6"]["f"][CURVE_FRAME - 1])

    def curve_point(n: int, acted_on: dict | None = None) -> dict:
        """f at frame 8 on the test trials of the IEN acted on (``acted_on``: its evaluation, if
        made), and of the adapted one, acted on or not (each IEN evaluated once)."""
        acted = f8(adapter.active_model, acted_on)
        adapted = acted if adapter.active_model is adapter.model else f8(adapter.model)
        return {"adaptation_reaches": n, "f_frame8": acted, "f_frame8_adapted": adapted}

    for i, tr in enumerate(adapt):
        if i in points:
            curve.append(curve_point(i))
        online_rows.append(evaluate_model(adapter.active_model, [tr], affordance, aff_net)["per_trial"][0])
        labels, boxes = affordance_scene(tr, affordance, aff_net)
        to_gt = np.arange(len(boxes)) if affordance == "oracle" else match_boxes(boxes, tr.cup_bboxes_px)
        reach = confirmed_reach(tr, labels, boxes, to_gt)
        if reach is None:
            skipped += 1
            continue
        update_s.append(adapter.add_reach(reach))
        update_cpu_s.append(adapter.last_update_cpu_s)
    result = evaluate_model(adapter.active_model, test, affordance, aff_net, baseline)
    curve.append(curve_point(adapt_first, result))
    result["adaptation"] = {
        "operator": operator, "adapt_first": adapt_first, "n_test": len(test),
        "started_from_state": None if state is None else str(state),
        "reaches_learnt": adapter.n_reaches, "reaches_skipped_no_box": skipped,
        "acting_on": "adapted" if adapter.active_model is adapter.model else "shipped",
        "prequential_scores": adapter.scores,
        "config": adapter.config.__dict__.copy(),
        "learning_curve": curve,
        "update_s": _stats(update_s), "update_cpu_s": _stats(update_cpu_s),
        "online": online_summary(online_rows, adapt),
    }
    return result, adapter


def _stats(values: list[float]) -> dict:
    """Median and max wall (or CPU) seconds of the updates."""
    return {"median": float(np.median(values)) if values else 0.0, "max": float(max(values)) if values else 0.0}


def online_summary(rows: list[dict], trials: list[Trial]) -> dict:
    """f / precision / recall over the adaptation trials, each scored before it was learnt."""
    if not rows:
        return {"n_trials": 0}
    targets = np.array([t.target_index for t in trials])
    declared = {f"{th}": np.array([np.where(np.array(r["declared"][f"{th}"]) == -2, 10 ** 6,
                                            np.array(r["declared"][f"{th}"])) for r in rows]) for th in TH_TARGETS}
    return {"n_trials": len(rows), "th_target": curves(declared, targets)}
