#!/usr/bin/env bash
# The README's main command: set up (if needed), then a small end-to-end RAVEN run on robosuite's Lift:
# collect scripted demos, train the cpu-small preset for a few minutes, evaluate, print the success rate,
# write the loss curve and rollout videos (under runs/demo/). Arguments go to examples/raven/demo.py.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh raven,sim,viz  # only what the demo needs; the test command adds the rest
export MUJOCO_GL=${MUJOCO_GL:-egl} PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl}
exec .venv/bin/python examples/raven/demo.py "$@"
