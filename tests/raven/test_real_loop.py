"""Runs ``real_loop_cases.py`` (the deployment loop and the recorder on the simulated UR5e) in a fresh process.

Those cases render through robosuite's offscreen EGL contexts. In a test worker that built and freed many
simulators before (seeded resets rebuild the model and its context), their frames came out as noise in CI
while the same cases pass in a process of their own; so they get one. The child's report is shown on failure.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.sim

CASES = Path(__file__).resolve().parent / "real_loop_cases.py"


def test_real_loop_cases_in_a_fresh_process():
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
           "PYOPENGL_PLATFORM": os.environ.get("PYOPENGL_PLATFORM", "egl")}
    cmd = [sys.executable, "-m", "pytest", "-p", "no:xdist", "-p", "no:cacheprovider", "-q", str(CASES)]
    result = subprocess.run(cmd, cwd=CASES.parents[2], env=env, capture_output=True, text=True, timeout=1200)
    assert result.returncode == 0, f"real_loop_cases.py failed:\n{result.stdout[-8000:]}\n{result.stderr[-2000:]}"
    assert " passed" in result.stdout and " failed" not in result.stdout
