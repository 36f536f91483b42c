"""The tasks' step limits: the default ``horizon`` and prior work's ``benchmark_horizon`` (``--max-steps benchmark``)."""

from __future__ import annotations

import pytest
from example_scripts import load_script
from tiny_models import one_camera_bc_config

from raven.checkpoint import save_model
from raven.policies import build_model
from raven.sim.tasks import TASKS, eval_horizon, get_task


def test_benchmark_horizons_are_prior_works_and_longer_than_the_defaults():
    # Diffusion Policy's robomimic tasks and EquiDiffPo's MimicGen tasks: 400 steps at 20 Hz (the RAVEN paper adopts them)
    assert {name: spec.benchmark_horizon for name, spec in TASKS.items()} == {
        "Lift": 400, "Stack": 400, "PickPlaceCan": 400, "NutAssemblySquare": 400, "TwoArmLift": None}
    for spec in TASKS.values():
        assert spec.benchmark_horizon is None or spec.benchmark_horizon > spec.horizon > 2 * spec.expert_steps - 1


def test_eval_horizon_resolves_numbers_benchmark_and_the_default():
    assert eval_horizon("Stack", None) is None  # the environment applies the task's horizon
    assert eval_horizon("Stack", 250) == 250
    assert eval_horizon("Stack", "250") == 250
    assert eval_horizon("Stack", "benchmark") == 400
    assert eval_horizon("TwoArmLift", "benchmark") == get_task("TwoArmLift").horizon  # no prior-work figure
    for bad in (0, -3, "abc", "4.5", True, 2.0):
        with pytest.raises(ValueError, match="max_steps must be a positive int or 'benchmark'"):
            eval_horizon("Stack", bad)
    with pytest.raises(ValueError, match="task must be one of"):
        eval_horizon("Stak", "benchmark")


def test_eval_script_takes_the_benchmark_step_limit_and_refuses_a_bad_one(tmp_path, capsys):
    cfg = one_camera_bc_config()
    save_model(tmp_path, build_model(cfg).state_dict(), cfg)
    eval_script = load_script("eval")
    settings, _ = eval_script.parse_args(["--checkpoint", str(tmp_path), "--task", "Stack", "--max-steps", "benchmark"])
    assert settings.max_steps == 400  # recorded as a number in result.json's settings
    settings, _ = eval_script.parse_args(["--checkpoint", str(tmp_path), "--task", "Stack", "--max-steps", "30"])
    assert settings.max_steps == 30
    settings, _ = eval_script.parse_args(["--checkpoint", str(tmp_path), "--task", "Stack"])
    assert settings.max_steps is None
    with pytest.raises(SystemExit):
        eval_script.parse_args(["--checkpoint", str(tmp_path), "--task", "Stack", "--max-steps", "long"])
    assert "max_steps must be a positive int or 'benchmark', got 'long'" in capsys.readouterr().err


def test_experiment_refuses_a_bad_step_limit_by_name(capsys):
    import experiment  # examples/raven/experiment.py
    assert experiment.parse_args(["--tasks", "Stack", "--eval-max-steps", "benchmark"]).eval_max_steps == "benchmark"
    with pytest.raises(SystemExit):
        experiment.parse_args(["--tasks", "Stack", "--eval-max-steps", "0"])
    assert "--eval-max-steps: max_steps must be a positive int or 'benchmark', got '0'" in capsys.readouterr().err
