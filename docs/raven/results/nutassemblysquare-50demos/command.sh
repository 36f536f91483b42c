#!/usr/bin/env bash
# How this directory was made (2026-12-17, the 2-core CPU, both trainings at once, one thread each; commit 94d980d).
# The step counts were sized to the step times measured in a first attempt's first 12 minutes (RAVEN 0.48 s,
# bc 0.52 s per step), which was stopped and started again from scratch; RAVEN trained 39.6 min, bc 38.7 min.
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/collect.py --task NutAssemblySquare --episodes 50 --out runs/square/data/NutAssemblySquare --workers 2 --seed 0
python examples/raven/experiment.py --tasks NutAssemblySquare --demos 50 --policies raven bc \
  --conditions nominal world-frame --train-steps 5400 --batch-size 32 \
  --policy-steps bc=4900 --policy-set raven:flow.samples_per_observation=8 bc:train.batch_size=64 \
  --eval-episodes 50 --workers 2 --jobs 2 --videos 1 --out runs/square
