#!/usr/bin/env bash
# Reproduces this checkpoint (CPU, 1 thread; deterministic for the same data, seed and
# checkpoints/affordance). Data: motion-triggered recordings (sim/user.py onset_delay_s 0-0.05 s),
# 156 training trials of the 6 training users, 50 test trials of the held-out user gus, 50
# validation trials of the held-out user hana (the checkpoint was chosen on hana, docs/ien.md).
# Recipe: the shared one (early windows, 3-px shifts) plus scene-input regularisation: half the
# windows take their scene masks from the AffordanceNet instead of ground truth, box edges
# jittered by 1 px, each mask-boundary pixel takes a neighbour's label with chance 0.3 (issue 5:
# learned vs oracle affordances).
set -euo pipefail
python -m sim.record --trials 156 --seed 1 --out /tmp/data2/train --workers 2
python -m sim.record --trials 50 --seed 2 --user gus --out /tmp/data2/test --workers 2
python -m sim.record --trials 50 --seed 3 --user hana --out /tmp/data2/val-hana --workers 2
python -m intent.train --modality depth --scene ao --data /tmp/data2/train --out runs/depth-ao --epochs 6 --seed 0 --checkpoint-every 100 --early-max-start 3 --shift-px 3 --learned-scene-prob 0.5 --box-jitter-px 1 --label-noise 0.3 --threads 1
cp runs/depth-ao/best/{config.json,model.safetensors,scene_baseline.json,training.json} checkpoints/depth-ao/
cp runs/depth-ao/train_log.txt checkpoints/depth-ao/
python -m intent.evaluate --checkpoint checkpoints/depth-ao --data /tmp/data2/test --json checkpoints/depth-ao/metrics.json --table
