#!/usr/bin/env bash
# How this directory was made (2026-12-18, the 2-core CPU, commit bdcdc47, one thread, the other core evaluating
# RAVEN's and RAVEN-abs's Stack checkpoints): the Diffusion Policy baseline on the 50 scripted Stack demonstrations
# of stack-45min (collect.py --task Stack --episodes 50 --seed 0, copied into runs/diffpo-stack-45min/data/Stack),
# 45 minutes of training by the clock (train.max_minutes: 8157 steps), evaluated nominally and in a world frame
# moved at every reset on the same 50 seeds as every Stack cell: the comparison set's world-frame cell for it,
# whose earlier one-budget checkpoint (diffpo-stack-curve-3x) was not kept.
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks Stack --demos 50 --policies diffpo --conditions nominal world-frame \
  --train-minutes 45 --batch-size 32 --eval-episodes 50 --workers 1 --jobs 1 --videos 1 --out runs/diffpo-stack-45min
