#!/usr/bin/env bash
# How this directory was made (2026-12-17, the 2-core CPU, both trainings at once, one thread each; commit 33b98c0).
# Both trainings were paused together for 151 s to time two configurations on a quiet machine; their metrics.csv
# `seconds` include that pause (RAVEN trained 42.1 min, bc 43.5 min without it).
export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl OMP_NUM_THREADS=1
python examples/raven/collect.py --task PickPlaceCan --episodes 50 --out runs/pickplacecan/data/PickPlaceCan --workers 2 --seed 0
python examples/raven/experiment.py --tasks PickPlaceCan --demos 50 --policies raven bc \
  --conditions nominal world-frame --train-steps 6000 --batch-size 32 \
  --policy-steps bc=5200 --policy-set raven:flow.samples_per_observation=8 bc:train.batch_size=64 \
  --eval-episodes 50 --workers 2 --jobs 2 --videos 1 --out runs/pickplacecan
# and, on the RAVEN checkpoint, executing 12 of the 16 predicted steps instead of 8 (run while CI shared the cores):
python examples/raven/eval.py --checkpoint runs/pickplacecan/runs/raven-PickPlaceCan-50demos --task PickPlaceCan \
  --episodes 50 --workers 1 --videos 0 --seed 100000 --set model.n_action_steps=12 \
  --out runs/pickplacecan/runs/raven-PickPlaceCan-50demos/eval-PickPlaceCan-nominal-exec12
# and, a second session (94d980d; flow5 with the render retry of the next commit), the same checkpoint on 50 other
# seeds (200000-200049), to confirm the settings chosen on the first 50: 8 executed steps (the preset), 12, 12 in a
# moved world frame, and 5 flow steps instead of 10:
for s in "exec8:" "exec12:model.n_action_steps=12" "flow5:flow.num_steps=5"; do
  n=${s%%:*}; o=${s#*:}
  python examples/raven/eval.py --checkpoint runs/pickplacecan/runs/raven-PickPlaceCan-50demos --task PickPlaceCan \
    --episodes 50 --seed 200000 --workers 2 --videos 0 ${o:+--set $o} \
    --out runs/pickplacecan/runs/raven-PickPlaceCan-50demos/eval-PickPlaceCan-seeds200000-$n
done
python examples/raven/eval.py --checkpoint runs/pickplacecan/runs/raven-PickPlaceCan-50demos --task PickPlaceCan \
  --episodes 50 --seed 200000 --workers 2 --videos 0 --world-frame --set model.n_action_steps=12 \
  --out runs/pickplacecan/runs/raven-PickPlaceCan-50demos/eval-PickPlaceCan-seeds200000-exec12-world-frame
