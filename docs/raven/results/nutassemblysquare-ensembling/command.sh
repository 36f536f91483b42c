#!/usr/bin/env bash
# How this directory was made (2026-12-18, the 2-core CPU, one thread per process, the other core training and
# evaluating Stack with the viewpoint perturbed, commit 3dacf90): RAVEN on NutAssemblySquare a second time, 50 new
# scripted demonstrations of the seeds 0-49, 45 minutes of training by the clock (7507 steps, k = 8 draws per
# observation), evaluated on the same 50 seeds as every NutAssemblySquare cell, executing 8 steps of each chunk:
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/collect.py --task NutAssemblySquare --episodes 50 --out runs/square-ens/data/NutAssemblySquare \
  --workers 2 --seed 0
python examples/raven/experiment.py --tasks NutAssemblySquare --demos 50 --policies raven --conditions nominal \
  --train-minutes 45 --batch-size 32 --policy-set raven:flow.samples_per_observation=8 \
  --eval-episodes 50 --workers 1 --jobs 1 --videos 1 --out runs/square-ens
# and re-planning at every step with temporal ensembling (started when the training ended, beside the evaluation above):
R=runs/square-ens/runs/raven-NutAssemblySquare-50demos
python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 50 --seed 100000 --workers 1 \
  --videos 1 --set model.chunk_blending=ensemble --set model.n_action_steps=1 \
  --out $R/eval-NutAssemblySquare-nominal-ensemble-n1
