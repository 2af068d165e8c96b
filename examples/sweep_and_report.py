"""A small sweep and its pooled report: the time saved at two latencies.

    python examples/sweep_and_report.py [OUT_DIR]

``scenarios.sweep`` runs every cell of a grid (here two one-way latencies) on the same trials,
appending each episode to OUT_DIR/episodes.jsonl as it ends (run it again: it goes on where it
stopped); ``scenarios.report`` then pools the folder (and any pickup --json files) into one
table. The same as the commands

    python -m scenarios.sweep --out OUT_DIR --latency-ms 100 400 --estimator nearest --trials 1
    python -m scenarios.report OUT_DIR --json OUT_DIR/pooled.json
"""

import json
import sys
import tempfile
from pathlib import Path

from scenarios import report, sweep


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tempfile.mkdtemp(prefix="sweep-")) / "sweep"
    # each CLI's main sets this process's thread counts (sim.cli.one_thread_per_process)
    rc = sweep.main(["--out", str(out), "--latency-ms", "100", "400", "--estimator", "nearest", "--trials", "1"])
    if rc:
        raise SystemExit(rc)
    summary = json.loads((out / "summary.json").read_text())
    for cell in summary["cells"]:
        saved = cell["modes"]["proactive"].get("time_saved_vs_reactive_s")
        print(f"latency {cell['cell']['latency_ms']:g} ms: proactive saves {saved:.2f} s" if saved is not None
              else f"latency {cell['cell']['latency_ms']:g} ms: no saving (an episode failed)")
    raise SystemExit(report.main([str(out), "--json", str(out / "pooled.json")]))


if __name__ == "__main__":
    main()
