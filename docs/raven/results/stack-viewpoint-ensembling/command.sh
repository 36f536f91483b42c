#!/usr/bin/env bash
# How this directory was made (2026-12-18, the 2-core CPU, one thread per process, the other core training
# NutAssemblySquare and then evaluating it): RAVEN on the viewpoint-perturbed Stack cell a second time, the recipe of
# stack-viewpoint-45min (45 minutes by the clock: 7541 steps, k = 8 draws per observation), at commit 3dacf90 (training
# takes the episodes in seed order, so its validation episodes differ from the first run's), on the same 50
# viewpoint-perturbed demonstrations (collect.py --task Stack --episodes 50 --seed 0 --viewpoint, copied into
# runs/stackvp2/data/Stack-viewpoint), evaluated on the same 50 seeds, executing 8 steps of each chunk:
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks Stack --demos 50 --viewpoint-demos 50 --viewpoint-tasks Stack \
  --policies raven --conditions viewpoint --train-minutes 45 --batch-size 32 \
  --policy-set raven:flow.samples_per_observation=8 --eval-episodes 50 --workers 1 --jobs 1 --videos 1 \
  --out runs/stackvp2
# and re-planning at every step with temporal ensembling. The first try (3dacf90) stopped in its second episode:
# "RenderError: camera 'agentview': 4 rendered frames in a row were corrupted", three environments in a row
# (render_rgb did not make the environment's GL context current before re-rendering). Run again at a2fe15c, which
# does; one episode (seed 100002) needed one rebuilt environment (render_retries: 1 in its result):
R=runs/stackvp2/runs/raven-Stack-viewpoint-50demos
python examples/raven/eval.py --checkpoint $R --task Stack --episodes 50 --seed 100000 --workers 1 --videos 1 \
  --viewpoint --set model.chunk_blending=ensemble --set model.n_action_steps=1 \
  --out $R/eval-Stack-viewpoint-ensemble-n1
