"""eval.py finds the training cameras and reports a worker's own error (issue 18, case 6)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from raven.errors import DatasetError, UserError, WorkerError
from raven.eval.rollout import EvalSettings, _policy_cameras, evaluate

ROOT = Path(__file__).resolve().parents[2]


def test_policy_cameras_come_from_the_model_config():
    from raven.config import preset

    cfg = preset("cpu-small")
    cfg.model.cameras = ("agentview", "robot0_eye_in_hand")
    assert _policy_cameras(SimpleNamespace(config=cfg)) == ["agentview", "robot0_eye_in_hand"]
    cfg.model.cameras = ()
    assert _policy_cameras(SimpleNamespace(config=cfg)) is None


def failing_loader(path: str, device: str = "cpu"):
    """A policy loader (resolved by name in the worker process) that fails like a damaged checkpoint."""
    raise DatasetError(f"{path}/model.safetensors: damaged (test)", path)


def test_a_worker_that_fails_while_starting_reports_its_error(tmp_path):
    settings = EvalSettings(checkpoint=str(tmp_path / "ckpt"), episodes=1, workers=1,
                            policy_loader=f"{__name__}:failing_loader")
    with pytest.raises(UserError, match="model.safetensors: damaged") as info:
        evaluate(settings, progress=False)
    assert isinstance(info.value, WorkerError) and "Traceback" in info.value.detail
    assert "DatasetError" in str(info.value) and "exited with code" not in str(info.value)


def test_eval_script_prints_one_line_without_traceback(tmp_path):
    script = ROOT / "examples" / "raven" / "eval.py"
    run = subprocess.run([sys.executable, str(script), "--checkpoint", str(tmp_path / "nothing"), "--episodes", "1",
                          "--workers", "1", "--no-progress"], capture_output=True, text=True, timeout=300)
    assert run.returncode == 2
    assert "Traceback" not in run.stderr and "no checkpoint" in run.stderr
