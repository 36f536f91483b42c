#!/usr/bin/env bash
# Build the Sphinx docs into docs/_build/html; any warning is an error.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
.venv/bin/python -m sphinx -W --keep-going -b html docs docs/_build/html
