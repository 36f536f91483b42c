#!/usr/bin/env bash
# How these directories were made (2026-12-18, the 2-core CPU, two trainings at a time with one thread each,
# commits e9fc046 and dd0d709): RAVEN cpu-small on NutAssemblySquare, 50 scripted demonstrations of the seeds 0-49,
# 45 minutes of training by the clock at batch 32, one change each from the preset, evaluated on the same 50 seeds
# (100000-100049) as every NutAssemblySquare cell, executing 8 steps of each chunk.
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/collect.py --task NutAssemblySquare --episodes 50 --out runs/square/data/NutAssemblySquare \
  --workers 2 --seed 0
for d in two-observation-steps backbone-32-64-128-128 k4; do
  mkdir -p runs/square-$d && ln -sfn ../square/data runs/square-$d/data  # the same demonstrations
done
common="--tasks NutAssemblySquare --demos 50 --policies raven --conditions nominal --train-minutes 45 --batch-size 32
        --eval-episodes 50 --workers 1 --jobs 1 --videos 1"
# two-observation-steps/ and backbone-32-64-128-128/ trained side by side (k = 8 draws per observation, as the two runs
# of ../nutassemblysquare-50demos and ../nutassemblysquare-ensembling):
python examples/raven/experiment.py $common --policy-set raven:flow.samples_per_observation=8 raven:model.n_obs_steps=2 \
  --out runs/square-two-observation-steps
python examples/raven/experiment.py $common --policy-set raven:flow.samples_per_observation=8 \
  raven:model.backbone_widths=32,64,128,128 --out runs/square-backbone-32-64-128-128
# images-128/: demonstrations and evaluations rendered at 128 x 128, the crop scaled with them (84 -> 76, 128 -> 116);
# trained beside k4/ (collected while the two evaluations above were paused: their "evaluation" minutes include that)
python examples/raven/collect.py --task NutAssemblySquare --episodes 50 --out runs/square-images-128/data/NutAssemblySquare \
  --workers 2 --seed 0 --height 128 --width 128
python examples/raven/experiment.py $common --height 128 --width 128 \
  --policy-set raven:flow.samples_per_observation=8 raven:model.crop_size=116 --out runs/square-images-128
# k4/: the preset as it is (four draws per observation: a cheaper step, more of them in the 45 minutes)
python examples/raven/experiment.py $common --out runs/square-k4
# and the k4 checkpoint executing 12 of the 16 predicted steps (as PickPlaceCan's target needed), beside its evaluation:
R=runs/square-k4/runs/raven-NutAssemblySquare-50demos
python examples/raven/eval.py --checkpoint $R --task NutAssemblySquare --episodes 50 --seed 100000 --workers 1 \
  --videos 1 --set model.n_action_steps=12 --out $R/eval-NutAssemblySquare-nominal-12-steps
