#!/usr/bin/env bash
# How this directory was made (2026-12-17, the 2-core CPU, both trainings at once, one thread each; commit f54ca2d).
# The 50 viewpoint-perturbed Stack demonstrations (agent-view camera orbited at every reset, +-40 deg yaw,
# +-20 deg pitch, seeded by the episode seed) were collected by a first invocation (4 min, 2 workers), whose
# trainings (5700 and 5000 steps) ran at 0.58 and 0.53 s per step in their first 12 minutes and were stopped and
# started again from scratch with step counts sized to 45 minutes; the rerun's RAVEN trained 37.6 min at 0.50 s
# per step, bc 46.1 min at 0.56 s. data/Stack holds the nominal demonstrations of stack-45min (not trained on).
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks Stack --demos 50 --viewpoint-demos 50 --viewpoint-tasks Stack \
  --policies raven bc --conditions viewpoint --train-steps 4500 --batch-size 32 \
  --policy-steps bc=4900 --policy-set raven:flow.samples_per_observation=8 bc:train.batch_size=64 \
  --eval-episodes 50 --workers 2 --jobs 2 --videos 1 --out runs/stack-viewpoint
