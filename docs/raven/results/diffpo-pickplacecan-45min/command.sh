#!/usr/bin/env bash
# How this directory was made (2026-12-18, the 2-core CPU, commit 88dc180, one thread, beside the Diffusion Policy
# baseline's Stack-viewpoint training of diffpo-stack-viewpoint-45min, the other core): the 50 scripted
# PickPlaceCan demonstrations collected by this invocation (collect.py --task PickPlaceCan --episodes 50 --seed 0,
# one worker, 10 min; the same validation episodes as pickplacecan-50demos: standing still 9.7 cm in both),
# 45 minutes of training (train.max_minutes: 8865 steps), the 50 seeded evaluation episodes nominal and in a
# moved world frame (one worker, 25 min for both).
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks PickPlaceCan --demos 50 --policies diffpo \
  --conditions nominal world-frame --train-minutes 45 --batch-size 32 \
  --eval-episodes 50 --workers 1 --jobs 1 --videos 1 --out runs/diffpo-pickplacecan
