#!/usr/bin/env bash
# How this directory was made (2026-12-18, the 2-core CPU, one thread per process, the other core training or
# evaluating other cells): RAVEN on the 50 scripted Stack demonstrations of stack-45min (collect.py --task Stack
# --episodes 50 --seed 0, copied into runs/stack-ensembling/data/Stack), 45 minutes of training by the clock
# (train.max_minutes: 6258 steps, commit 0426d37; the preset's and the comparison's k = 8 draws per observation),
# evaluated on the same 50 seeds as every Stack cell, executing 8 steps of each chunk (the default):
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/experiment.py --tasks Stack --demos 50 --policies raven --conditions nominal world-frame \
  --train-minutes 45 --batch-size 32 --policy-set raven:flow.samples_per_observation=8 \
  --eval-episodes 50 --workers 1 --jobs 1 --videos 1 --out runs/stack-ensembling
# and the same checkpoint re-planning at every step with ACT's temporal ensembling (commit bdcdc47):
R=runs/stack-ensembling/runs/raven-Stack-50demos
python examples/raven/eval.py --checkpoint $R --task Stack --episodes 50 --seed 100000 --workers 1 --videos 1 \
  --set model.chunk_blending=ensemble --set model.n_action_steps=1 --out $R/eval-Stack-nominal-ensemble-n1
python examples/raven/eval.py --checkpoint $R --task Stack --episodes 50 --seed 100000 --workers 1 --videos 0 \
  --world-frame --set model.chunk_blending=ensemble --set model.n_action_steps=1 --out $R/eval-Stack-world-frame-ensemble-n1
