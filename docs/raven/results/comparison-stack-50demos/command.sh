#!/usr/bin/env bash
# How this directory was made (2026-12-18, the 2-core CPU, two steps at once, one thread each, nothing else
# running but a 4-minute test run at the start; commit a9a1b5a, whose experiment.py runs a finished training's
# evaluations before the trainings not yet started; the first 14 minutes ran at 2d5f818 and were resumed from
# their checkpoints, train.max_minutes counting the seconds each checkpoint recorded).
# Issue 14 item 7: the policies of the comparison set not yet measured on Stack (EquiDiffPo, ACT, RAVEN-abs),
# each given the 45 minutes of training of the other policies' Stack cells (train.max_minutes), on the 50
# scripted Stack demonstrations (collect.py --task Stack --episodes 50 --seed 0, the demonstrations of
# stack-45min) and the 50 viewpoint-perturbed ones of diffpo-stack-viewpoint-45min (copied into data/), evaluated
# on the same 50 seeded episodes (seeds 100000-100049) as RAVEN, bc and the Diffusion Policy baseline there.
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks Stack --demos 50 --viewpoint-demos 50 --viewpoint-tasks Stack \
  --policies equidiffpo act raven-abs --conditions nominal world-frame viewpoint --train-minutes 45 --batch-size 32 \
  --eval-episodes 50 --workers 2 --jobs 2 --videos 1 --out runs/comparison-stack
