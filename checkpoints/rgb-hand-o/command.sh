#!/usr/bin/env bash
# Reproduces this checkpoint (CPU, 1 thread; deterministic for the same data and seed).
set -euo pipefail
python -m sim.record --trials 156 --seed 1 --out /tmp/data/train --workers 2
python -m sim.record --trials 50 --seed 2 --user gus --out /tmp/data/test --workers 2
python -m intent.train --modality rgb-hand --scene o --data /tmp/data/train --out runs/rgb-hand-o --epochs 3 --seed 0 --checkpoint-every 100 
cp runs/rgb-hand-o/best/{config.json,model.safetensors,scene_baseline.json} checkpoints/rgb-hand-o/
python -m intent.evaluate --checkpoint checkpoints/rgb-hand-o --data /tmp/data/test --json checkpoints/rgb-hand-o/metrics.json --table
