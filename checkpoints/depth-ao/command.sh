#!/usr/bin/env bash
# Reproduces this checkpoint (CPU, 1 thread; deterministic for the same data and seed).
set -euo pipefail
python -m sim.record --trials 156 --seed 1 --out /tmp/data/train --workers 2
python -m sim.record --trials 50 --seed 2 --user gus --out /tmp/data/test --workers 2
python -m intent.train --modality depth --scene ao --data /tmp/data/train --out runs/depth-ao --epochs 3 --seed 0 --checkpoint-every 100 
cp runs/depth-ao/best/{config.json,model.safetensors,scene_baseline.json} checkpoints/depth-ao/
python -m intent.evaluate --checkpoint checkpoints/depth-ao --data /tmp/data/test --json checkpoints/depth-ao/metrics.json --table
