"""Generator versus human reach-to-grasp data, side by side.

    python scripts/calibrate_user.py [--per-style 30] [--json OUT.json]

Statistics and cleaning rules: sim/calibration.py; discussion: docs/user-model.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from sim.calibration import comparison_table, generator_statistics, human_statistics, summarize  # noqa: E402
from sim.user import HELD_OUT_USERS, NAMED_USERS, TRAIN_USERS  # noqa: E402


@dataclass
class CalibrateConfig:
    per_style: int = 30
    json: Path | None = None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-style", type=int, default=CalibrateConfig.per_style)
    ap.add_argument("--json", type=Path, default=None)
    cfg = CalibrateConfig(**{k.replace("-", "_"): v for k, v in vars(ap.parse_args(argv)).items()})

    human_rows, excluded = human_statistics()
    human = summarize(human_rows)
    print(f"human: {len(human_rows)} trials used, excluded {excluded} (movement end occluded)")
    result = {"human": human, "human_excluded": excluded}
    for label, names in (("train users", TRAIN_USERS), ("held-out users", HELD_OUT_USERS)):
        rows = generator_statistics([NAMED_USERS[n] for n in names], cfg.per_style)
        gen = summarize(rows)
        result[label] = gen
        print(f"\n== generator, {label} ({', '.join(names)}; {len(rows)} reaches) vs human ==")
        print(comparison_table(human, gen))
    if cfg.json:
        cfg.json.write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
