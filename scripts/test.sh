#!/usr/bin/env bash
# The README's test command: set up (if needed), then run the whole test suite.
# Extra arguments go to pytest, e.g. `bash scripts/test.sh tests/groups -x`.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl} PYOPENGL_PLATFORM=${PYOPENGL_PLATFORM:-egl}
export HYPOTHESIS_PROFILE=${HYPOTHESIS_PROFILE:-ci}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1}
exec .venv/bin/python -m pytest -n "${GEOTOK_TEST_WORKERS:-2}" "$@"
