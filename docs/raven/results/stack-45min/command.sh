#!/usr/bin/env bash
# How this directory was made (2026-12-17, the 2-core CPU, both trainings at once, one thread each, while
# helper sessions ran tests at nice 19): the 50 scripted Stack demonstrations of stack-cpu-small-6000
# (collect.py --task Stack --episodes 50 --seed 0), then
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks Stack --demos 50 --policies raven bc \
  --conditions nominal world-frame --train-steps 6000 --batch-size 32 \
  --policy-steps bc=5000 --policy-set raven:flow.samples_per_observation=8 bc:train.batch_size=64 \
  --eval-episodes 50 --workers 2 --jobs 2 --videos 1 --out runs/stack-45min
# and, on the RAVEN checkpoint, executing 12 of the 16 predicted steps instead of 8:
python examples/raven/eval.py --checkpoint runs/stack-45min/runs/raven-Stack-50demos --task Stack --episodes 50 \
  --workers 1 --videos 0 --seed 100000 --set model.n_action_steps=12 \
  --out runs/stack-45min/runs/raven-Stack-50demos/eval-Stack-nominal-exec12
