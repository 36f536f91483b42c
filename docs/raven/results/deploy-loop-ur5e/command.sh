#!/usr/bin/env bash
# How this directory was made (2026-12-17, the 2-core CPU, nothing else running): a UR5e Lift policy (30 scripted
# demonstrations, the demo's cpu-small recipe, 2000 steps, one thread), then the deployment loop on the simulated UR5e
# at the paper's 5 Hz, 5 seeded episodes per mode, at most 100 ticks.
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/collect.py --task Lift --episodes 30 --out data/lift-ur5e --robots UR5e --workers 2 --seed 0
python examples/raven/train.py --dataset data/lift-ur5e --preset cpu-small train.run_name=lift-ur5e train.threads=1
# with 300 ms added to every prediction (what the paper preset costs here), all four modes:
python benchmarks/deploy_loop.py --checkpoint runs/lift-ur5e --task Lift --robot UR5e --rate 5 --episodes 5 \
  --max-steps 100 --added-latency-ms 300 --json deploy_slow.json | tee deploy_slow.log
# the policy as it is (an eager cpu-small chunk, about 80 ms on this day's machine):
python benchmarks/deploy_loop.py --checkpoint runs/lift-ur5e --task Lift --robot UR5e --rate 5 --episodes 5 \
  --max-steps 100 --modes sync,async:crossfade --json deploy_fast.json | tee deploy_fast.log
# the slow case again with the longest tick recorded (added to the script after the first run):
python benchmarks/deploy_loop.py --checkpoint runs/lift-ur5e --task Lift --robot UR5e --rate 5 --episodes 5 \
  --max-steps 100 --added-latency-ms 300 --modes sync,async:crossfade --json deploy_slow2.json
