#!/usr/bin/env bash
# How this directory was made (2026-12-18, the 2-core CPU, commit d3cc309, one thread, the other core running the
# Diffusion Policy baseline's evaluations): RAVEN on the viewpoint-perturbed Stack cell again, this time with the
# whole 45 minutes (train.max_minutes: 8016 steps; stack-viewpoint-50demos trained 4500 steps in 37.6 min), on the
# demonstrations of diffpo-stack-viewpoint-45min (copied into runs/stack-viewpoint-45min/data/Stack-viewpoint; the
# same validation episodes as stack-viewpoint-50demos: standing still 4.3 cm), evaluated on the same 50 seeds
# (one worker), and again at prior work's 400 steps (eval-Stack-viewpoint-400steps.json).
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks Stack --demos 50 --viewpoint-demos 50 --viewpoint-tasks Stack \
  --policies raven --conditions viewpoint --train-minutes 45 --batch-size 32 \
  --policy-set raven:flow.samples_per_observation=8 --eval-episodes 50 --workers 1 --jobs 1 --videos 1 \
  --out runs/stack-viewpoint-45min
python examples/raven/eval.py --checkpoint runs/stack-viewpoint-45min/runs/raven-Stack-viewpoint-50demos --task Stack \
  --episodes 50 --seed 100000 --workers 1 --videos 0 --max-steps benchmark --viewpoint \
  --out runs/stack-viewpoint-45min/runs/raven-Stack-viewpoint-50demos/eval-Stack-viewpoint-400steps
# 2026-12-18 afternoon: the same checkpoint with the closed loop re-planning and ensembling the overlapping chunks
# (model.chunk_blending=ensemble, ACT's k = 0.01): a chunk every 2 steps (commit 0426d37, when the ensemble averaged
# rotations by successive slerps) and every step (commit bdcdc47, their chordal mean), one worker each, beside a
# training on the other core.
for n in 2 1; do
  python examples/raven/eval.py --checkpoint runs/stack-viewpoint-45min/runs/raven-Stack-viewpoint-50demos --task Stack \
    --episodes 50 --seed 100000 --workers 1 --videos 1 --viewpoint \
    --set model.chunk_blending=ensemble --set model.n_action_steps=$n \
    --out runs/stack-viewpoint-45min/runs/raven-Stack-viewpoint-50demos/eval-Stack-viewpoint-ensemble-n$n
done
