"""The tasks' step limits (the default ``horizon`` and prior work's ``benchmark_horizon``, ``--max-steps
benchmark``), and what experiment.py passes on to collection and evaluation."""

from __future__ import annotations

import json
from pathlib import Path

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


def test_experiment_collects_and_evaluates_at_the_image_size_it_is_given(tmp_path, monkeypatch, capsys):
    """``--height/--width`` reach both the collection and every evaluation (a policy trained on 128 x 128
    frames is evaluated on 128 x 128 frames); 84 x 84 by default; a size below one pixel is refused by name."""
    import experiment  # examples/raven/experiment.py

    def commands(argv: list[str], out: Path) -> list[list[str]]:
        exp = experiment.Experiment(experiment.parse_args(argv + ["--tasks", "Stack", "--out", str(out)]))
        calls: list[list[str]] = []

        def run(name: str, cmd: list[str]) -> None:
            calls.append(cmd)
            if name.startswith("eval-"):  # what eval.py would leave behind
                out = Path(cmd[cmd.index("--out") + 1])
                out.mkdir(parents=True, exist_ok=True)
                (out / "result.json").write_text(json.dumps({"episodes": [{"success": True}]}))

        monkeypatch.setattr(exp, "_run", run)
        monkeypatch.setattr(exp, "write", lambda: None)
        exp.collect("Stack", viewpoint=False)
        exp.evaluate(out / "runs" / "raven", experiment.Cell("Stack", 2, "raven", "nominal"))
        return calls

    def size(cmd: list[str]) -> tuple[str, str]:
        return cmd[cmd.index("--height") + 1], cmd[cmd.index("--width") + 1]

    collect, evaluate = commands(["--height", "128", "--width", "112"], tmp_path / "sized")
    assert Path(collect[1]).name == "collect.py" and Path(evaluate[1]).name == "eval.py"
    assert size(collect) == size(evaluate) == ("128", "112")
    assert [size(c) for c in commands([], tmp_path / "default")] == [("84", "84"), ("84", "84")]
    with pytest.raises(SystemExit):
        experiment.parse_args(["--tasks", "Stack", "--height", "0"])
    assert "--height/--width: expected positive image sizes in pixels, got 0 x 84" in capsys.readouterr().err


def test_experiment_collects_with_the_action_noise_it_is_given(tmp_path, monkeypatch, capsys):
    """``--action-noise`` reaches the collections (nominal and viewpoint), is absent by default, and a malformed one
    is refused by name before any work."""
    import experiment  # examples/raven/experiment.py

    def collect_commands(argv: list[str], out: Path) -> list[list[str]]:
        exp = experiment.Experiment(experiment.parse_args(argv + ["--tasks", "Stack", "--out", str(out)]))
        calls: list[list[str]] = []
        monkeypatch.setattr(exp, "_run", lambda name, cmd: calls.append(cmd))
        exp.collect("Stack", viewpoint=False)
        exp.collect("Stack", viewpoint=True)
        return calls

    noise = "pos_std=0.004,rot_std=0.03"
    for cmd in collect_commands(["--action-noise", noise], tmp_path / "noisy"):
        assert cmd[cmd.index("--action-noise") + 1] == noise
    assert all("--action-noise" not in cmd for cmd in collect_commands([], tmp_path / "clean"))
    with pytest.raises(SystemExit):
        experiment.parse_args(["--tasks", "Stack", "--action-noise", "pos=1"])
    assert "--action-noise: expected KEY=VALUE pairs" in capsys.readouterr().err
