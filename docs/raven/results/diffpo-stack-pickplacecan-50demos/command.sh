#!/usr/bin/env bash
# How this directory was made (2026-12-17, the 2-core CPU, both trainings at once, one thread each, nothing else
# running; commit 5450057): the Diffusion Policy baseline (its cpu-small preset, lr 1e-3) on the 50 scripted Stack
# demonstrations of stack-45min and the 50 PickPlaceCan demonstrations of pickplacecan-50demos (collect.py
# --task T --episodes 50 --seed 0), evaluated on the same 50 seeded episodes as RAVEN and bc there. The step count
# was fixed before the rate was known (0.33 s per step); the session had no time to restart with more, so the
# baseline trained about 33 minutes, against RAVEN's 46 (Stack) and 42 (PickPlaceCan).
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks Stack PickPlaceCan --demos 50 --policies diffpo --conditions nominal \
  --train-steps 6000 --batch-size 32 --eval-episodes 50 --workers 2 --jobs 2 --videos 1 --out runs/diffpo-harder
