#!/usr/bin/env bash
# How this directory was made (2026-12-17, the 2-core CPU, both trainings at once, one thread each). The step
# counts were sized from the first 160 steps (0.9 s per step for both); the steady rate on the quiet machine was
# 1.04 s per step, and other work of the session (benchmark compiles, tests) shared the cores for about 20 minutes,
# so the trainings took 57.5 min (RAVEN) and 49.1 min (bc) of wall time, over the 45-minute budget.
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/collect.py --task TwoArmLift --episodes 50 --out runs/twoarmlift/data/TwoArmLift --workers 2 --seed 0
python examples/raven/experiment.py --tasks TwoArmLift --demos 50 --policies raven bc \
  --conditions nominal world-frame --train-steps 2900 --batch-size 32 \
  --policy-steps bc=2400 --policy-set raven:flow.samples_per_observation=8 bc:train.batch_size=64 \
  --eval-episodes 50 --workers 2 --jobs 2 --videos 1 --out runs/twoarmlift
# and RAVEN's checkpoint at step 2000 (saved 41.7 min into its training; the cosine schedule ran to 2900):
python examples/raven/eval.py --checkpoint runs/twoarmlift/runs/raven-TwoArmLift-50demos/checkpoints/step_00002000 \
  --task TwoArmLift --episodes 50 --workers 1 --videos 0 --seed 100000 \
  --out runs/twoarmlift/runs/raven-TwoArmLift-50demos/eval-TwoArmLift-nominal-step2000
python examples/raven/eval.py --checkpoint runs/twoarmlift/runs/raven-TwoArmLift-50demos/checkpoints/step_00002000 \
  --task TwoArmLift --episodes 50 --workers 2 --videos 0 --seed 100000 --world-frame \
  --out runs/twoarmlift/runs/raven-TwoArmLift-50demos/eval-TwoArmLift-world-frame-step2000
