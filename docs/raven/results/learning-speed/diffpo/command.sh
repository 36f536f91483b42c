#!/usr/bin/env bash
# The Diffusion Policy baseline in the demo's cell (2026-12-17, commit 33b98c0): the demo's 30 Lift demonstrations
# (runs/demo/data/lift), the baseline's cpu-small preset, 1900 steps at batch 32. The budget is RAVEN's: on the quiet
# machine, one after the other at 2 threads, a step cost 0.202 s (baseline) against 0.192 s (RAVEN), so 1900 steps
# cost what the demo's 2000 RAVEN steps cost (6.4 min). It trained at one thread while evaluations shared the cores.
set -e
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/train.py --dataset runs/demo/data/lift --policy diffpo --preset cpu-small train.steps=1900 \
  train.run_name=diffpo-lift train.runs_dir=runs/learning-speed train.threads=1
python examples/raven/eval.py --checkpoint runs/learning-speed/diffpo-lift --task Lift --episodes 50 --workers 1 \
  --videos 1 --seed 100000 --out runs/learning-speed/diffpo-lift/eval-Lift
