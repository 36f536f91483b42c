#!/usr/bin/env bash
# How this directory was made (2026-12-17, the 2-core CPU, commit f54ca2d): the README main command's 30 Lift
# demonstrations (collected by a fresh-clone `bash scripts/demo.sh` at d7d9467), two shorter cpu-small trainings
# side by side, one thread each, at nice 19 while other trainings had the cores (their wall times mean nothing),
# each evaluated on the demo's 50 seeded episodes.
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/train.py --dataset runs/demo/data/lift --preset cpu-small train.steps=1600 \
  train.run_name=k4s1600 train.runs_dir=runs/demo-budget train.threads=1
python examples/raven/train.py --dataset runs/demo/data/lift --preset cpu-small train.steps=1200 \
  flow.samples_per_observation=8 train.run_name=k8s1200 train.runs_dir=runs/demo-budget train.threads=1
for run in k4s1600 k8s1200; do
  python examples/raven/eval.py --checkpoint runs/demo-budget/$run --task Lift --episodes 50 --workers 1 \
    --seed 100000 --videos 0 --out runs/demo-budget/$run/eval-Lift
done
