"""Aggregating pickup episodes: completion time per mode, time saved, oracle share; pooling result files.

    python -m scenarios.report PATH ... [--json OUT] [--plot DIR]

pools the episodes of pickup results (the ``--json`` file of ``python -m scenarios.pickup``) and
sweep folders (``python -m scenarios.sweep --out DIR``) into one summary (docs/episode-format.md).
``--plot DIR``: for each eye-tracker setting a given sweep varies (``--gaze-accuracy-deg``,
``--gaze-lead-s``, ``--gaze-lookahead-rate``), ``DIR/gaze_<setting>.png`` (``gaze_accuracy_deg.png``,
...): the time saved against reactive (%, 95 % interval) and the wrong commits per episode
against it, one line per mode and other setting the sweep varies (``plot_gaze_axes``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenarios.config import ADAPTIVE, MODES, PickupError
from scenarios.sweep_files import BASE_AXES, GAZE_AXES, read_grid, read_records
from sim.cli import OneLineArgumentParser, check_output_dir, check_output_file, fail


def mean_ci95(values: list[float]) -> dict:
    """Mean and a 95% Student-t interval of the mean (the mean itself for one value)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=np.float64)
    if len(x) == 0:
        return {"mean": None, "ci95": [None, None], "n": 0}
    m = float(x.mean())
    if len(x) < 2:
        return {"mean": m, "ci95": [m, m], "n": 1}
    from scipy import stats

    half = float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / math.sqrt(len(x)))
    return {"mean": m, "ci95": [m - half, m + half], "n": int(len(x))}


def aggregate(episodes: list[dict]) -> dict:
    """Per-mode summary in the documented JSON layout.

    Completion times are compared on the trials that every compared mode completed, so that
    a failed episode does not make a mode look faster; failures count in ``success_rate``.
    """
    modes = [m for m in MODES if any(e["mode"] == m for e in episodes)]
    by_mode = {m: {e["trial"]: e for e in episodes if e["mode"] == m} for m in modes}
    common = set.intersection(*[{t for t, e in by_mode[m].items() if e["success"]} for m in modes]) if modes else set()
    out: dict = {}
    for m in modes:
        eps = list(by_mode[m].values())
        times = [by_mode[m][t]["completion_s"] for t in sorted(common)]
        out[m] = {
            "completion_s": mean_ci95(times),
            "success_rate": float(np.mean([e["success"] for e in eps])) if eps else 0.0,
            "wrong_cup_grasps": int(sum(e["wrong_cup_grasp"] for e in eps)),
            "wrong_commits": int(sum(e["wrong_commits"] for e in eps)),
            "retargets": int(sum(e["retargets"] for e in eps)),
            "safety_events": int(sum(_safety_events(e) for e in eps)),
            "grasp_substitution_rate": float(np.mean([bool(e.get("grasp_substituted")) for e in eps])) if eps else 0.0,
            "n_episodes": len(eps),
        }
    if "reactive" in out and common:
        base = np.array([by_mode["reactive"][t]["completion_s"] for t in sorted(common)])
        oracle = (np.array([by_mode["oracle"][t]["completion_s"] for t in sorted(common)])
                  if "oracle" in out else None)
        for m in modes:
            if m == "reactive":
                continue
            mine = np.array([by_mode[m][t]["completion_s"] for t in sorted(common)])
            saved = float(np.mean(base - mine))
            out[m]["time_saved_vs_reactive_s"] = saved
            # the interval of the paired per-trial savings (the sweep's plots draw it)
            out[m]["time_saved_vs_reactive_ci95_s"] = mean_ci95(list(base - mine))["ci95"]
            out[m]["time_saved_vs_reactive_pct"] = float(100.0 * saved / np.mean(base))
            if oracle is not None:
                oracle_saved = float(np.mean(base - oracle))
                out[m]["oracle_share"] = float(saved / oracle_saved) if oracle_saved > 1e-9 else None
    return out


# ----------------------------------------------------------------------------- blocks of trials
BLOCK_TRIALS = 10  # trials per block of the per-block table
BLOCK_KEYS = ("time_saved_vs_reactive_pct", "oracle_share", "wrong_commits")  # aggregate's, per block


def trial_position(trial) -> int:
    """A trial's index within its run: the trial itself, or the last part of a pooled key (source, seed, trial)."""
    return int(trial[-1]) if isinstance(trial, tuple) else int(trial)


def shows_blocks(episodes: list[dict]) -> bool:
    """The per-block table is worth showing: a run of two blocks or more, or an adaptive estimator's
    (its trials are one operator's session, and the blocks show it learning)."""
    return any(e.get("estimator") == ADAPTIVE for e in episodes) or \
        any(trial_position(e["trial"]) >= BLOCK_TRIALS for e in episodes)


def block_summary(episodes: list[dict], size: int = BLOCK_TRIALS) -> dict[str, list[dict]]:
    """Per mode other than reactive, per block of ``size`` consecutive trials (trials 0-9, 10-19, ...
    of a run; pooled runs' k-th blocks together): ``aggregate`` over the block's episodes of every
    mode, so, as for the whole run, on the block's trials every mode completed, the saving only
    where reactive ran them and the oracle share only where the oracle did too."""
    by_block: dict[int, list[dict]] = {}
    for ep in episodes:
        by_block.setdefault(trial_position(ep["trial"]) // size, []).append(ep)
    out: dict[str, list[dict]] = {}
    for k in sorted(by_block):
        for mode, s in aggregate(by_block[k]).items():
            if mode == "reactive":
                continue
            mine = sorted({trial_position(e["trial"]) for e in by_block[k] if e["mode"] == mode})
            out.setdefault(mode, []).append({"block": k, "trials": [mine[0], mine[-1]], "n_episodes": s["n_episodes"],
                                             "n_compared": s["completion_s"]["n"],
                                             **{key: s.get(key) for key in BLOCK_KEYS}})
    return {m: out[m] for m in MODES if m in out}


def summary_of(episodes: list[dict]) -> dict:
    """``aggregate``, and where the per-block table is shown (``shows_blocks``) each mode's ``blocks``."""
    summary = aggregate(episodes)
    if shows_blocks(episodes):
        for mode, blocks in block_summary(episodes).items():
            summary[mode]["blocks"] = blocks
    return summary


def format_blocks(summary: dict) -> str:
    """The per-block table of a summary with ``blocks`` ("" without)."""
    rows = [(m, b) for m, s in summary.items() for b in s.get("blocks", [])]
    if not rows:
        return ""
    head = f"{'mode':<10} {'trials':<8} {'saved %':>8} {'oracle share':>13} {'wrong commits':>14}"
    lines = [f"per block of {BLOCK_TRIALS} consecutive trials", head, "-" * len(head)]
    for m, b in rows:
        trials = f"{b['trials'][0]}-{b['trials'][1]}"
        lines.append(f"{m:<10} {trials:<8} {_number(b['time_saved_vs_reactive_pct'], '8.1f'):>8} "
                     f"{_number(b['oracle_share'], '13.2f'):>13} {b['wrong_commits']:>14d}")
    return "\n".join(lines)


def _number(v, spec: str) -> str:
    """A table cell: the number, or "-" where there is none (no baseline, no oracle)."""
    return format(v, spec) if isinstance(v, (int, float)) else "-"


def _safety_events(ep: dict) -> int:
    """Control ticks with a limit violation plus ticks with a collision (0 for an episode that never moved)."""
    s = ep.get("safety") or {}
    return int(s.get("limit_violations", 0)) + int(s.get("collisions", 0))


def format_table(summary: dict) -> str:
    head = f"{'mode':<10} {'completion s (95% CI)':<26} {'saved s':>8} {'saved %':>8} {'oracle share':>13} " \
           f"{'success':>8} {'wrong cup':>10} {'wrong commits':>14} {'viol+coll':>10}"
    lines = [head, "-" * len(head)]
    for m, s in summary.items():
        c = s["completion_s"]
        ci = f"{c['mean']:.2f} [{c['ci95'][0]:.2f}, {c['ci95'][1]:.2f}]" if c["mean"] is not None else "n/a"

        def fmt(key, spec, s=s):
            return _number(s.get(key), spec)

        lines.append(f"{m:<10} {ci:<26} {fmt('time_saved_vs_reactive_s', '8.2f'):>8} "
                     f"{fmt('time_saved_vs_reactive_pct', '8.1f'):>8} {fmt('oracle_share', '13.2f'):>13} "
                     f"{s['success_rate']:>8.2f} {s['wrong_cup_grasps']:>10d} {s['wrong_commits']:>14d} "
                     f"{s.get('safety_events', 0):>10d}")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- gaze plots
GAZE_AXIS_NAMES = {"gaze_accuracy_deg": "eye tracker accuracy (deg)", "gaze_lead_s": "target fixation lead (s)",
                   "gaze_lookahead_rate": "look-ahead rate (share of reaches)"}


def varied_gaze_axes(grid: dict) -> list[str]:
    """The tracker settings a sweep's grid (sweep.json) gives more than one value."""
    return [a for a in GAZE_AXES if len(grid.get(a) or [None]) > 1]


def gaze_points(sweeps: list[tuple[str, dict]], axis: str) -> dict[str, list[tuple]]:
    """{line label: [(value, saving %, ci low, ci high, wrong commits per episode)] by value} over
    the cells of the sweeps (name, summary with ``grid`` and ``cells``) that vary ``axis``: one line
    per mode other than reactive and per other setting the sweep varies (and per sweep, for several)."""
    mine = [(name, sm) for name, sm in sweeps if axis in varied_gaze_axes(sm["grid"])]
    lines: dict[str, list[tuple]] = {}
    for name, sm in mine:
        grid = sm["grid"]
        others = [a for a in (*BASE_AXES, *GAZE_AXES) if a != axis and len(grid.get(a) or [None]) > 1]
        for c in sm["cells"]:
            cell = c["cell"]
            for mode, s in c["modes"].items():
                if mode == "reactive":
                    continue
                base = (c["modes"].get("reactive") or {}).get("completion_s", {}).get("mean")
                pct, ci = s.get("time_saved_vs_reactive_pct"), s.get("time_saved_vs_reactive_ci95_s")
                lo, hi = ([100.0 * v / base for v in ci] if pct is not None and base and None not in ci
                          else [pct, pct])
                wrong = s["wrong_commits"] / s["n_episodes"] if s["n_episodes"] else float("nan")
                bits = [mode, str(cell["estimator"])] + [f"{a} {cell.get(a)}" if a != "checkpoint"
                                                         else Path(str(cell.get(a))).name for a in others]
                label = (f"{name}: " if len(mine) > 1 else "") + ", ".join(bits)
                lines.setdefault(label, []).append((float(cell[axis]), pct, lo, hi, wrong))
    return {k: sorted(v) for k, v in lines.items()}


def plot_gaze_axes(summary: dict | list[tuple[str, dict]], out: Path) -> list[Path]:
    """Per tracker setting a sweep varies, ``out/gaze_<setting>.png``: the time saved against reactive
    (% of reactive's completion time, the paired 95 % interval) and the wrong commits per episode
    against the setting. ``summary``: a sweep's summary.json (``scenarios.sweep.summarise``), or
    several as (name, summary). Returns the files written (none where no sweep varies one)."""
    sweeps = [("", summary)] if isinstance(summary, dict) else list(summary)
    axes = [a for a in GAZE_AXES if any(a in varied_gaze_axes(sm["grid"]) for _, sm in sweeps)]
    if not axes:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for axis in axes:
        fig, (ax_s, ax_w) = plt.subplots(1, 2, figsize=(10.0, 4.0))
        for label, pts in gaze_points(sweeps, axis).items():
            x, y, lo, hi, wrong = (list(v) for v in zip(*pts))
            if any(v is not None for v in y):
                xs = [a for a, b in zip(x, y) if b is not None]
                ys, los, his = ([v for v, b in zip(col, y) if b is not None] for col in (y, lo, hi))
                ax_s.errorbar(xs, ys, yerr=[[a - b for a, b in zip(ys, los)], [b - a for a, b in zip(ys, his)]],
                              marker="o", capsize=3, label=label)
            ax_w.plot(x, wrong, marker="o", label=label)
        ax_s.axhline(0.0, color="grey", lw=0.8)
        ax_s.set_ylabel("time saved vs reactive (%), 95 % CI")
        ax_w.set_ylabel("wrong commits per episode")
        ax_w.set_ylim(bottom=0.0)
        for ax in (ax_s, ax_w):
            ax.set_xlabel(GAZE_AXIS_NAMES[axis])
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7)
        fig.suptitle(f"what gaze is worth: saving and wrong commits against the {GAZE_AXIS_NAMES[axis]}")
        fig.tight_layout()
        out.mkdir(parents=True, exist_ok=True)
        paths.append(out / f"{axis}.png")  # gaze_accuracy_deg.png, ...
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def sweep_summaries(sources: list[Source]) -> list[tuple[str, dict]]:
    """The sweep folders among ``sources``, each as (folder, a summary of its cells: grid and cells)."""
    by_folder: dict[str, dict] = {}
    for s in sources:
        if s.kind != "sweep":
            continue
        sm = by_folder.setdefault(s.path, {"grid": read_grid(Path(s.path)) or {}, "cells": []})
        sm["cells"].append({"cell": s.cell, "modes": aggregate(s.episodes)})
    return [(Path(k).name, v) for k, v in by_folder.items()]


# ----------------------------------------------------------------------------- pooling result files
PROG = "python -m scenarios.report"
EPISODE_KEYS = ("mode", "trial", "success", "completion_s", "wrong_cup_grasp", "wrong_commits", "retargets")  # aggregate's


class ReportError(ValueError):
    """A path that is neither a pickup result nor a sweep folder: reported as one line."""


@dataclass
class Source:
    """Episodes run on one set of trials with one set of settings: a pickup result, or one sweep cell."""

    path: str
    kind: str  # "pickup" | "sweep"
    seed: int | None  # the trial seed (config.seed of a pickup result, the sweep's --seed)
    episodes: list[dict]
    cell: dict | None = None  # the sweep cell's flags

    @property
    def name(self) -> str:
        if self.cell is None:
            return self.path
        return f"{self.path} [{', '.join(f'{k} {v}' for k, v in self.cell.items())}]"


def check_episodes(where: str, episodes: list) -> None:
    """Each is an episode dict with what ``aggregate`` reads; one per (trial, mode)."""
    seen = set()
    for i, ep in enumerate(episodes):
        if not isinstance(ep, dict):
            raise ReportError(f"{where}: episode {i} is not a JSON object")
        missing = [k for k in EPISODE_KEYS if k not in ep]
        if missing:
            raise ReportError(f"{where}: episode {i} has no {', '.join(map(repr, missing))} (not a pickup episode)")
        if ep["mode"] not in MODES:
            raise ReportError(f"{where}: episode {i} has mode {ep['mode']!r}, not one of {', '.join(MODES)}")
        if (ep["trial"], ep["mode"]) in seen:
            raise ReportError(f"{where}: two {ep['mode']} episodes of trial {ep['trial']}")
        seen.add((ep["trial"], ep["mode"]))


def read_pickup_result(path: Path) -> Source:
    """A ``python -m scenarios.pickup --json`` file: {"config", "modes", "episodes"}."""
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path}: not JSON ({exc.msg}, line {exc.lineno})") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path}: cannot read it ({exc})") from None
    if not (isinstance(data, dict) and isinstance(data.get("config"), dict) and isinstance(data.get("episodes"), list)):
        raise ReportError(f'{path}: not a pickup result (a JSON object with "config" and "episodes", as '
                          "python -m scenarios.pickup --json writes)")
    check_episodes(str(path), data["episodes"])
    return Source(str(path), "pickup", data["config"].get("seed"), data["episodes"])


def read_sweep_folder(folder: Path) -> list[Source]:
    """A ``python -m scenarios.sweep --out DIR`` folder: one source per cell, in the order the cells first appear."""
    if not (folder / "episodes.jsonl").is_file():
        raise ReportError(f"{folder}: a folder without episodes.jsonl (not a sweep folder)")
    seed = (read_grid(folder) or {}).get("seed")
    cells: dict[str, Source] = {}
    for rec in read_records(folder / "episodes.jsonl"):
        key = json.dumps(rec["cell"], sort_keys=True)
        cells.setdefault(key, Source(str(folder), "sweep", seed, [], rec["cell"]))
        cells[key].episodes.append({**rec["episode"], "trial": rec["trial"], "mode": rec["mode"]})
    for source in cells.values():
        check_episodes(source.name, source.episodes)
    return list(cells.values())


def read_sources(paths: list[Path]) -> list[Source]:
    seen: set[Path] = set()
    sources: list[Source] = []
    for path in paths:
        if path.resolve() in seen:
            raise ReportError(f"{path} is given twice")
        seen.add(path.resolve())
        if path.is_dir():
            sources += read_sweep_folder(path)
        elif path.is_file():
            sources.append(read_pickup_result(path))
        else:
            raise ReportError(f"{path}: no such file or folder")
    return sources


def pool(sources: list[Source]) -> dict:
    """One summary of every source's episodes. Each episode is keyed by (source, seed, trial): the
    same trial index in two files (or two sweep cells) is two trials, so modes are compared on
    the trials of one source, never across sources run with other settings."""
    episodes = [{**ep, "trial": (s.name, s.seed, ep["trial"])} for s in sources for ep in s.episodes]
    if not episodes:
        raise ReportError("no episodes in the given paths")
    return {"sources": [{"path": s.path, "kind": s.kind, "cell": s.cell, "seed": s.seed,
                         "n_episodes": len(s.episodes)} for s in sources],
            "n_episodes": len(episodes), "modes": summary_of(episodes)}


def main(argv: list[str] | None = None) -> int:
    ap = OneLineArgumentParser(prog=PROG, description="Pool pickup results (python -m scenarios.pickup --json) and "
                               "sweep folders (python -m scenarios.sweep --out) into one summary and table.")
    ap.add_argument("paths", nargs="+", type=Path, metavar="PATH", help="a pickup result .json or a sweep folder")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="write the pooled summary here")
    ap.add_argument("--plot", type=Path, default=None, metavar="DIR",
                    help="draw the time saved and the wrong commits against each eye-tracker setting a given sweep "
                         "varies (--gaze-accuracy-deg, --gaze-lead-s, --gaze-lookahead-rate): DIR/gaze_<setting>.png (gaze_accuracy_deg.png, ...)")
    ns = ap.parse_args(argv)
    try:
        if ns.json is not None:
            try:
                check_output_file(ns.json, "--json")
            except ValueError as exc:
                raise ReportError(str(exc)) from None
        if ns.plot is not None:
            try:
                check_output_dir(ns.plot, "--plot")
            except ValueError as exc:
                raise ReportError(str(exc)) from None
        sources = read_sources(ns.paths)
        result = pool(sources)
    except (ReportError, PickupError) as exc:  # PickupError: a sweep file's (scenarios.sweep_files.SweepError)
        return fail(PROG, exc)
    for s in result["sources"]:
        print(f"{Source(s['path'], s['kind'], s['seed'], [], s['cell']).name}: {s['n_episodes']} episodes")
    print(f"pooled {result['n_episodes']} episodes; modes compared on the trials of each source\n")
    print(format_table(result["modes"]))
    blocks = format_blocks(result["modes"])
    if blocks:
        print(f"\n{blocks}")
    if ns.json is not None:
        ns.json.write_text(json.dumps(result, indent=2) + "\n")
    if ns.plot is not None:
        paths = plot_gaze_axes(sweep_summaries(sources), ns.plot)
        for path in paths:
            print(f"plot: {path}")
        if not paths:
            print("--plot: no given sweep varies an eye-tracker setting (--gaze-accuracy-deg, --gaze-lead-s, "
                  "--gaze-lookahead-rate): no plot")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
