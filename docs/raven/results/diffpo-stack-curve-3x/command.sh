#!/usr/bin/env bash
# How this directory was made (2026-12-18, the 2-core CPU, commit 2628cd6 with learning_curve.py --steps of 1580e7e).
# The budget is the 45 minutes of the Stack cells (stack-45min), translated into the baseline's steps at the rate
# it trained in the cells (one thread, two trainings at once: 0.32 s per step): 8400 steps at batch 32. To fit the
# session, both runs here trained alone at 2 threads (0.18 to 0.26 s per step), so their wall-clock seconds are not the
# budget's; the steps are. The data: the 50 scripted Stack demonstrations of stack-45min (collect.py --task Stack
# --episodes 50 --seed 0); the evaluation: the same 50 seeded episodes (seeds 100000-100049).
set -e
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl
# 1. one run of three budgets (25200 steps, its cosine decay ending there), a checkpoint every half budget; the
#    training was paused while each checkpoint was evaluated
OMP_NUM_THREADS=2 python examples/raven/train.py --dataset data/stack --policy diffpo --preset cpu-small \
  train.steps=25200 train.batch_size=32 train.checkpoint_every=4200 train.keep_checkpoints=100 \
  train.run_name=diffpo-Stack-3x train.threads=2
for s in 4200 8400 16800 25200; do
  OMP_NUM_THREADS=1 python examples/raven/learning_curve.py --run runs/diffpo-Stack-3x --task Stack --episodes 50 \
    --workers 2 --seed 100000 --steps $s --out-name eval-Stack-50
done
# 2. the baseline's own one-budget run (8400 steps, its cosine decay ending at one budget)
OMP_NUM_THREADS=2 python examples/raven/train.py --dataset data/stack --policy diffpo --preset cpu-small \
  train.steps=8400 train.batch_size=32 train.run_name=diffpo-Stack-1x train.threads=2
OMP_NUM_THREADS=1 python examples/raven/eval.py --checkpoint runs/diffpo-Stack-1x --task Stack --episodes 50 \
  --workers 2 --videos 1 --seed 100000 --out runs/diffpo-Stack-1x/eval-Stack-nominal
python docs/raven/results/diffpo-stack-curve-3x/plot.py  # curve.png
