#!/usr/bin/env bash
# Reproduces this checkpoint (CPU, 1 thread; deterministic for the same data and seed).
set -euo pipefail
python -m sim.record --trials 156 --seed 1 --out /tmp/data/train --workers 2
python -m sim.record --trials 50 --seed 2 --user gus --out /tmp/data/test --workers 2
python -m intent.train --modality rgb --scene ao --data /tmp/data/train --out runs/rgb-ao --epochs 3 --seed 0 --checkpoint-every 100 
cp runs/rgb-ao/best/{config.json,model.safetensors,scene_baseline.json} checkpoints/rgb-ao/
python -m intent.evaluate --checkpoint checkpoints/rgb-ao --data /tmp/data/test --json checkpoints/rgb-ao/metrics.json --table
