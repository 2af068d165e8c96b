#!/usr/bin/env bash
# Reproduces this checkpoint (CPU, 1 thread; deterministic for the same data and seed).
set -euo pipefail
python -m sim.record --trials 156 --seed 1 --out /tmp/data/train --workers 2
python -m sim.record --trials 50 --seed 2 --user gus --out /tmp/data/test --workers 2
python -m intent.train --modality rgb-hand --scene ao --data /tmp/data/train --out runs/rgb-hand-ao --epochs 3 --seed 0 --checkpoint-every 100 
cp runs/rgb-hand-ao/best/{config.json,model.safetensors,scene_baseline.json} checkpoints/rgb-hand-ao/
python -m intent.evaluate --checkpoint checkpoints/rgb-hand-ao --data /tmp/data/test --json checkpoints/rgb-hand-ao/metrics.json --table
