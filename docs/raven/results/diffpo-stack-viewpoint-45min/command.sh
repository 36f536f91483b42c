#!/usr/bin/env bash
# How this directory was made (2026-12-18, the 2-core CPU, commit 6d41785, one thread, beside the Diffusion Policy
# baseline's PickPlaceCan training of diffpo-pickplacecan-45min, the other core): the 50 viewpoint-perturbed
# Stack demonstrations collected by this invocation (collect.py --task Stack --episodes 50 --seed 0 --viewpoint,
# one worker, 6 min; the same validation episodes as stack-viewpoint-50demos: standing still 4.3 cm in both),
# 45 minutes of training (train.max_minutes: 8983 steps), the 50 seeded evaluation episodes with the viewpoint
# perturbed (one worker, 8 min).
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks Stack --demos 50 --viewpoint-demos 50 --viewpoint-tasks Stack \
  --policies diffpo --conditions viewpoint --train-minutes 45 --batch-size 32 \
  --eval-episodes 50 --workers 1 --jobs 1 --videos 1 --out runs/diffpo-stack-viewpoint
