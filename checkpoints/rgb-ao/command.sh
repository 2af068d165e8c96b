#!/usr/bin/env bash
# Reproduces this checkpoint (CPU, 1 thread; deterministic for the same data and seed).
# Data: motion-triggered recordings (sim/user.py onset_delay_s 0-0.05 s), 156 training trials of the
# 6 training users, 50 test trials of the held-out user gus.
set -euo pipefail
python -m sim.record --trials 156 --seed 1 --out /tmp/data2/train --workers 2
python -m sim.record --trials 50 --seed 2 --user gus --out /tmp/data2/test --workers 2
python -m intent.train --modality rgb --scene ao --data /tmp/data2/train --out runs/rgb-ao --epochs 6 --seed 0 --checkpoint-every 100 --early-max-start 3 --shift-px 3
cp runs/rgb-ao/best/{config.json,model.safetensors,scene_baseline.json,training.json} checkpoints/rgb-ao/
cp runs/rgb-ao/train_log.txt checkpoints/rgb-ao/
python -m intent.evaluate --checkpoint checkpoints/rgb-ao --data /tmp/data2/test --json checkpoints/rgb-ao/metrics.json --table
