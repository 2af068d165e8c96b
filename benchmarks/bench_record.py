"""Recording speed against the issue-3 target: the original study's data size (156 training +
50 test trials, 60 frames each) in <= 3 minutes on this 2-core machine.

    python benchmarks/bench_record.py [--trials 206] [--workers 2] [--out DIR]

Records ``--trials`` trials with ``python -m sim.record``'s code path (fresh folder, nothing
skipped) and prints wall time, trials/s and frames/s, the pass/fail against 180 s (scaled
to the trial count when fewer than 206 are recorded), and the CPU time of the recorder and its
workers. Other jobs on the machine slow the wall time down: the load average is printed next
to it, and CPU time / workers estimates the wall time on otherwise idle cores.
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from sim.record import record_dataset
from sim.trial_maker import RecordConfig

TARGET_S_FOR_206 = 180.0


@dataclass
class BenchRecordConfig:
    trials: int = 206
    workers: int = 2
    out: Path | None = None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--trials", type=int, default=BenchRecordConfig.trials)
    ap.add_argument("--workers", type=int, default=BenchRecordConfig.workers)
    ap.add_argument("--out", type=Path, default=None)
    cfg = BenchRecordConfig(**vars(ap.parse_args()))
    out = cfg.out or Path(tempfile.mkdtemp(prefix="bench_record_"))
    if out.exists():
        shutil.rmtree(out)
    def cpu_s() -> float:
        r = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        return sum(x.ru_utime + x.ru_stime for x in r)

    cpu0 = cpu_s()
    try:
        res = record_dataset(RecordConfig(out=out, seed=12345, trials=cfg.trials, workers=cfg.workers))
    finally:
        if cfg.out is None:
            shutil.rmtree(out, ignore_errors=True)
    cpu = cpu_s() - cpu0
    target = TARGET_S_FOR_206 * cfg.trials / 206
    load = os.getloadavg()
    print(f"recorded {res['recorded']} trials x 60 frames with {cfg.workers} workers in {res['seconds']:.1f} s: "
          f"{res['recorded'] / res['seconds']:.2f} trials/s, {res['frames_per_s']:.1f} frames/s "
          f"(load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f})")
    print(f"CPU time of the recorder and its workers: {cpu:.1f} s ({cpu / max(res['recorded'], 1):.2f} s per trial); "
          f"on {cfg.workers} otherwise idle cores that is ~{cpu / cfg.workers:.0f} s wall")
    ok = res["seconds"] <= target
    print(f"target <= {target:.0f} s: {'PASS' if ok else 'FAIL'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
