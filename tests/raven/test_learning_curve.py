"""learning_curve.py: which checkpoints it evaluates, and the points it joins with metrics.csv."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "examples" / "raven"))

import learning_curve  # noqa: E402  (examples/raven/learning_curve.py)
from raven.checkpoint import CONFIG_FILE, MODEL_FILE  # noqa: E402


def _run(tmp_path: Path, steps: list[int]) -> Path:
    for step in steps:  # what list_checkpoints takes for a complete checkpoint: its two files
        ckpt = tmp_path / "checkpoints" / f"step_{step:08d}"
        ckpt.mkdir(parents=True)
        (ckpt / MODEL_FILE).write_bytes(b"")
        (ckpt / CONFIG_FILE).write_text("{}")
    return tmp_path


def test_steps_select_those_checkpoints_in_order(tmp_path):
    run = _run(tmp_path, [4200, 8400, 12600, 16800])
    ckpts = sorted((run / "checkpoints").iterdir())
    assert learning_curve.select_checkpoints(ckpts, None) == ckpts
    chosen = learning_curve.select_checkpoints(ckpts, [16800, 8400, 8400])
    assert [c.name for c in chosen] == ["step_00008400", "step_00016800"]


def test_a_step_without_a_checkpoint_is_refused_naming_those_there_are(tmp_path):
    run = _run(tmp_path, [4200, 8400])
    with pytest.raises(SystemExit, match=r"no checkpoint of step\(s\) \[5000\]; the run has \[4200, 8400\]"):
        learning_curve.select_checkpoints(sorted((run / "checkpoints").iterdir()), [5000, 8400])


def test_points_join_each_evaluated_checkpoint_with_its_metrics_row(tmp_path):
    run = _run(tmp_path, [10, 20])
    (run / "metrics.csv").write_text("step,seconds,val_pos_error,val_pos_error_hold\n10,5.0,0.02,0.04\n20,9.5,,\n")
    rate = {"rate": 0.5, "low": 0.3, "high": 0.7, "successes": 5, "trials": 10}
    out = run / "checkpoints" / "step_00000020" / "eval-Lift-10"
    out.mkdir()
    (out / "result.json").write_text(json.dumps({"success_rate": rate, "lifted_rate": rate}))
    points = learning_curve.curve_points(run, "eval-Lift-10")
    assert points == [{"step": 20, "seconds": 9.5, "success_rate": rate, "lifted_rate": rate,
                       "val_pos_error": None, "val_pos_error_hold": None}]
