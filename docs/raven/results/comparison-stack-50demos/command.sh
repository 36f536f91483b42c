#!/usr/bin/env bash
# How this directory was made (2026-12-18, the 2-core CPU, two steps at once, one thread each; commit a9a1b5a,
# whose experiment.py runs a finished training's evaluations before the trainings not yet started).
# Issue 14 item 7: the policies of the comparison set not yet measured on Stack (EquiDiffPo, ACT, RAVEN-abs),
# each given the 45 minutes of training of the other policies' Stack cells (train.max_minutes), on the 50
# scripted Stack demonstrations (collect.py --task Stack --episodes 50 --seed 0, the demonstrations of
# stack-45min) and the 50 viewpoint-perturbed ones of diffpo-stack-viewpoint-45min (copied into data/), evaluated
# on the same 50 seeded episodes (seeds 100000-100049) as RAVEN, bc and the Diffusion Policy baseline there.
# The invocation was stopped and resumed twice (each training goes on from its last checkpoint, and
# train.max_minutes counts the training seconds the checkpoint recorded, so no budget was lost or gained):
# - after 14 minutes, to move from 2d5f818 to a9a1b5a (the scheduling above); a 4-minute test ran meanwhile;
# - after 75 minutes, with --policies reordered (act raven-abs equidiffpo, as below, instead of equidiffpo act
#   raven-abs), so that ACT's viewpoint training ran before EquiDiffPo's within the session. EquiDiffPo's viewpoint
#   training was stopped after about 15 of its minutes to free a core (not evaluated: results.md has no cell for it);
#   RAVEN-abs's viewpoint training ran to its 45 minutes, then the invocation was stopped and its evaluation run by
#   hand with two workers (seeded episodes: the outcomes do not depend on the workers), the tables rewritten from the
#   finished steps.
# While RAVEN-abs's viewpoint training ran, the docs build and tests ran on the other core.
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks Stack --demos 50 --viewpoint-demos 50 --viewpoint-tasks Stack \
  --policies act raven-abs equidiffpo --conditions nominal world-frame viewpoint --train-minutes 45 --batch-size 32 \
  --eval-episodes 50 --workers 2 --jobs 2 --videos 1 --out runs/comparison-stack
# and ACT's nominal checkpoint without temporal ensembling (8 executed steps per chunk; commit 61081f2's loader
# accepts the override):
python examples/raven/eval.py --checkpoint runs/comparison-stack/runs/act-Stack-50demos --task Stack --episodes 50 \
  --seed 100000 --workers 1 --videos 0 --set act.temporal_agg=false \
  --out runs/comparison-stack/runs/act-Stack-50demos/eval-Stack-nominal-no-ensembling
python examples/raven/eval.py --checkpoint runs/comparison-stack/runs/raven-abs-Stack-viewpoint-50demos --task Stack \
  --episodes 50 --workers 2 --seed 100000 --videos 1 --viewpoint \
  --out runs/comparison-stack/runs/raven-abs-Stack-viewpoint-50demos/eval-Stack-viewpoint
# 2026-12-18 afternoon (one thread each, beside RAVEN's trainings of stack-ensembling): EquiDiffPo's viewpoint cell,
# resumed from its step-500 checkpoint with the seconds it had recorded (commit 8760f50; 2801 steps in 45.3 min):
python examples/raven/experiment.py --tasks Stack --demos 50 --viewpoint-demos 50 --viewpoint-tasks Stack \
  --policies equidiffpo --conditions viewpoint --train-minutes 45 --batch-size 32 \
  --eval-episodes 50 --workers 1 --jobs 1 --videos 1 --out runs/comparison-stack
# and RAVEN-abs's nominal checkpoint evaluated again after its start noise moved into the end effector's frame
# (commit bdcdc47; the evaluations with the noise drawn in the world frame are kept as eval-*-world-noise.json):
python examples/raven/eval.py --checkpoint runs/comparison-stack/runs/raven-abs-Stack-50demos --task Stack \
  --episodes 50 --workers 1 --seed 100000 --videos 1 --out runs/comparison-stack/runs/raven-abs-Stack-50demos/eval-Stack-nominal
python examples/raven/eval.py --checkpoint runs/comparison-stack/runs/raven-abs-Stack-50demos --task Stack \
  --episodes 50 --workers 1 --seed 100000 --videos 0 --world-frame \
  --out runs/comparison-stack/runs/raven-abs-Stack-50demos/eval-Stack-world-frame
# results.json rewritten from every finished step of the directory (Experiment.train on finished runs and
# Experiment.evaluate on finished evaluations, then Experiment.write: no training).
