"""What the estimator is worth, and whether a wrong one can cost the task: the robot side's targets.

    python -m benchmarks.bench_estimators [--seeds 100 200 300 400 500] [--trials 10]
        [--estimators ien uniform random nearest wrong-until-confirm] [--workers 2] [--json OUT]
        [--plan-clock charged|free|wall]

On the same trials (fresh reaches of the held-out simulated user, ``--trials`` per seed, as
``python -m scenarios.pickup --seed S`` makes them; saved once under ``--cache``): reactive and oracle once, proactive with each
estimator, and hedge with the IEN. Prints, per estimator, completion (mean and 95 % CI over
the trials every compared mode completed), saving against reactive, oracle share, wrong
commits, success, wrong-cup grasps and safety events (limit-violation ticks + collision ticks),
every failed episode with its cause, and the robustness check: trials reactive completed that proactive did not (must be 0 whatever
the estimator). Episodes are independent, so ``--workers`` processes share them; the results do
not depend on how many.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from scenarios.jsonable import json_default
from scenarios.pickup import PickupConfig, load_models, load_trials
from scenarios.report import aggregate, format_table

ESTIMATORS = ("ien", "uniform", "random", "nearest", "wrong-until-confirm")


@dataclasses.dataclass
class BenchConfig:
    seeds: tuple[int, ...] = (100, 200, 300, 400, 500)
    trials: int = 10
    estimators: tuple[str, ...] = ESTIMATORS
    workers: int = 2
    json: Path | None = None
    cache: Path = Path(tempfile.gettempdir()) / "teleop-intent-bench-trials"  # the trials, made once per seed
    plan_clock: str = "charged"  # (control.plan_clock) charged, free or wall


def runs(cfg: BenchConfig) -> list[tuple[int, str, str]]:
    """(seed, mode, estimator) of every block of episodes: one block per seed and run."""
    out = []
    for seed in cfg.seeds:
        out += [(seed, "reactive", "ien"), (seed, "oracle", "ien"), (seed, "hedge", "ien")]
        out += [(seed, "proactive", e) for e in cfg.estimators]
    return out


def make_trials(args: tuple[int, int, Path]) -> list[Path]:
    """The seed's fresh reaches (those ``python -m scenarios.pickup --seed S`` makes), saved once."""
    seed, trials, cache = args
    folder = cache / f"seed_{seed}"
    files = [folder / f"trial_{i:03d}.npz" for i in range(trials)]
    if not all(f.is_file() for f in files):
        from sim.recording import save_trial

        folder.mkdir(parents=True, exist_ok=True)
        for f, trial in zip(files, load_trials(PickupConfig.of(trials=trials, seed=seed))):
            save_trial(f, trial)
    return files


def run_block(args: tuple[int, str, str, list[Path]]) -> list[dict]:
    """The episodes of one (seed, mode, estimator) over the seed's trials (one process)."""
    from scenarios.episode import run_episode
    from sim.recording import load_trial

    seed, mode, estimator, files, plan_clock = args
    cfg = PickupConfig.of(**{mode: True}, trials=len(files), seed=seed, estimator=estimator, plan_clock=plan_clock)
    models, episodes = load_models(cfg), []
    for i, f in enumerate(files):
        ep = run_episode(load_trial(f), i, mode, cfg, models)
        ep.update(seed=seed, estimator=estimator)
        episodes.append(ep)
        print(f"seed {seed} trial {i} {mode:9s} {estimator:20s} completion {ep['completion_s']} "
              f"{'ok' if ep['success'] else 'FAILED ' + ep['reason']} wall {ep['wall_s']:.1f} s", file=sys.stderr,
              flush=True)
    return episodes


def summarise(episodes: list[dict], estimators: tuple[str, ...]) -> dict:
    """Per run (hedge, and proactive with each estimator): its summary beside reactive and
    oracle on the same trials, and the trials reactive completed that it did not."""
    base = [e for e in episodes if e["mode"] in ("reactive", "oracle")]
    rows = {}
    for name in ("hedge", *estimators):
        mine = [e for e in episodes if e["mode"] == "hedge"] if name == "hedge" else [
            e for e in episodes if e["mode"] == "proactive" and e["estimator"] == name]
        summary = aggregate([{**e, "trial": (e["seed"], e["trial"])} for e in base + mine])
        rows[name] = summary["hedge" if name == "hedge" else "proactive"] | {"lost_to_reactive": _lost(base, mine)}
        rows["reactive"], rows["oracle"] = summary["reactive"], summary["oracle"]
    return rows


def _lost(base: list[dict], mine: list[dict]) -> int:
    """Trials reactive completed that this run did not."""
    done = {(e["seed"], e["trial"]) for e in base if e["mode"] == "reactive" and e["success"]}
    return sum(1 for e in mine if (e["seed"], e["trial"]) in done and not e["success"])


def render(rows: dict) -> str:
    order = ["reactive", "oracle", *[k for k in rows if k not in ("reactive", "oracle")]]
    table = format_table({k[:10]: rows[k] for k in order}).splitlines()
    lost = ["lost"] + ["-" * 4] + [str(rows[k].get("lost_to_reactive", "-")) for k in order]
    return "\n".join(f"{line}  {extra:>5}" for line, extra in zip(table, lost))


def render_planning(episodes: list[dict]) -> str:
    """Per run: the planning charged to the clock per episode (median, largest), and the work."""
    import numpy as np

    lines = ["planning per episode: charged s median / largest; work s median"]
    runs_ = sorted({(e["mode"], e["estimator"]) for e in episodes})
    for mode, est in runs_:
        mine = [e["control"] for e in episodes if (e["mode"], e["estimator"]) == (mode, est) and "control" in e]
        charged = [sum(c["plans_charged_s"]) for c in mine]
        work = [sum(c["plans_work_s"]) for c in mine]
        lines.append(f"  {mode:9s} {est:20s} {np.median(charged):6.3f} / {max(charged):6.3f}; {np.median(work):6.3f}")
    return "\n".join(lines)


def render_failures(episodes: list[dict]) -> str:
    """Every episode that did not pick its cup, with the cause its report names."""
    failed = [e for e in episodes if not e["success"]]
    lines = [f"failures: {len(failed)} of {len(episodes)} episodes"]
    lines += [f"  seed {e['seed']} trial {e['trial']} {e['mode']} {e['estimator']}: {e['reason']}" for e in failed]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(BenchConfig.seeds))
    ap.add_argument("--trials", type=int, default=BenchConfig.trials)
    ap.add_argument("--estimators", nargs="+", default=list(ESTIMATORS))
    ap.add_argument("--workers", type=int, default=BenchConfig.workers)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--cache", type=Path, default=BenchConfig.cache, help="where the trials are kept between runs")
    ap.add_argument("--plan-clock", choices=("charged", "free", "wall"), default=BenchConfig.plan_clock,
                    help="planning on the simulated clock (pickup --plan-clock)")
    ns = ap.parse_args(argv)
    cfg = BenchConfig(tuple(ns.seeds), ns.trials, tuple(ns.estimators), ns.workers, ns.json, ns.cache, ns.plan_clock)
    with ProcessPoolExecutor(max_workers=cfg.workers) as pool:
        files = dict(zip(cfg.seeds, pool.map(make_trials, [(s, cfg.trials, cfg.cache) for s in cfg.seeds])))
        blocks = [(seed, mode, est, files[seed], cfg.plan_clock) for seed, mode, est in runs(cfg)]
        episodes = [ep for block in pool.map(run_block, blocks) for ep in block]
    rows = summarise(episodes, cfg.estimators)
    print(render(rows))
    print(render_planning(episodes))
    print(render_failures(episodes))
    if cfg.json is not None:
        cfg.json.parent.mkdir(parents=True, exist_ok=True)
        # the trials are named by their seeds; where this machine kept them and the output are not settings
        settings = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in ("json", "cache")}
        cfg.json.write_text(json.dumps({"config": settings, "summary": rows, "episodes": episodes},
                                       indent=1, default=json_default) + "\n")
    return 0


if __name__ == "__main__":
    from sim.cli import one_thread_per_process

    one_thread_per_process()  # (this process's; the episodes' CLIs set the same)
    raise SystemExit(main())
