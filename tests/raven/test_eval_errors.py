"""eval.py finds the training cameras and reports a worker's own error (issue 18, case 6)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from raven.errors import DatasetError, UserError, WorkerError
from raven.eval.rollout import EvalSettings, evaluate, policy_cameras

ROOT = Path(__file__).resolve().parents[2]


def test_policy_cameras_come_from_the_model_config():
    from raven.config import preset

    cfg = preset("cpu-small")
    cfg.model.cameras = ("agentview", "robot0_eye_in_hand")
    assert policy_cameras(SimpleNamespace(config=cfg)) == ["agentview", "robot0_eye_in_hand"]
    cfg.model.cameras = ()
    assert policy_cameras(SimpleNamespace(config=cfg)) is None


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


class _CountingEnv:
    """A tiny seeded environment: success at step ``seed % 5 + 2``; the first one a worker builds breaks its
    render context (every frame corrupted) at step 2 of seed 100001, as EGL on Mesa llvmpipe does rarely."""

    horizon = 20
    built = 0  # per worker process

    def __init__(self, broken: bool) -> None:
        self.broken, self.seed, self.t = broken, 0, 0

    def reset(self, seed: int):
        self.seed, self.t = seed, 0
        return {"t": 0}

    def step(self, action, render: bool = True):
        from raven.sim.cameras import RenderError

        self.t += 1
        if self.broken and self.seed == 100_001 and self.t == 2:
            raise RenderError("camera 'agentview': 4 rendered frames in a row were corrupted (test)")
        return {"t": self.t}, 0.0, False, {"success": self.t == self.seed % 5 + 2}

    def close(self) -> None:
        pass


def counting_env(settings, cameras):
    """An ``env_factory``: the first environment of each worker is broken (or every one with ``max_steps=7``)."""
    _CountingEnv.built += 1
    return _CountingEnv(broken=_CountingEnv.built == 1 or settings.max_steps == 7)


class _StillPolicy:
    def reset(self) -> None:
        pass

    def select_action(self, obs):
        return 0


def still_policy(path: str, device: str = "cpu"):
    return _StillPolicy()


@pytest.mark.parametrize("render_retries", [1, 2])
def test_an_episode_whose_frames_cannot_be_rendered_runs_again_in_a_rebuilt_environment(tmp_path, render_retries):
    settings = EvalSettings(checkpoint=str(tmp_path), episodes=3, workers=1, render_retries=render_retries,
                            policy_loader=f"{__name__}:still_policy", env_factory=f"{__name__}:counting_env")
    results = evaluate(settings, progress=False)
    assert [r.seed for r in results] == [100_000, 100_001, 100_002]
    assert [r.steps for r in results] == [2, 3, 4]  # the retried episode ran to its own end
    assert all(r.success for r in results)
    assert [r.extra.get("render_retries", 0) for r in results] == [0, 1, 0]


def test_an_episode_that_never_renders_fails_the_evaluation_after_its_retries(tmp_path):
    settings = EvalSettings(checkpoint=str(tmp_path), episodes=2, workers=1, max_steps=7, render_retries=2,
                            policy_loader=f"{__name__}:still_policy", env_factory=f"{__name__}:counting_env")
    with pytest.raises(WorkerError, match=r"RenderError: seed 100001 \(episode 1\), in 3 environments: camera 'agentview'.*corrupted"):
        evaluate(settings, progress=False)
    with pytest.raises(ValueError, match="render_retries"):
        evaluate(EvalSettings(checkpoint=str(tmp_path), render_retries=-1), progress=False)


def test_render_retries_rebuild_between_tries_and_give_up_after_the_last():
    """The one retry loop evaluation and collection share: a rebuild after each RenderError, the attempt number
    passed to the run, the last error raised."""
    from raven.sim.cameras import RenderError, run_with_render_retries

    calls: list[str] = []

    def flaky(attempt: int) -> str:
        calls.append(f"run {attempt}")
        if attempt < 2:
            raise RenderError("corrupted (test)")
        return "episode"

    assert run_with_render_retries(flaky, lambda: calls.append("rebuild"), retries=2) == ("episode", 2)
    assert calls == ["run 0", "rebuild", "run 1", "rebuild", "run 2"]
    calls.clear()
    with pytest.raises(RenderError, match="corrupted"):
        run_with_render_retries(flaky, lambda: calls.append("rebuild"), retries=1)
    assert calls == ["run 0", "rebuild", "run 1"]  # no rebuild after the last try
    assert run_with_render_retries(lambda attempt: attempt, lambda: None, retries=0) == (0, 0)
    with pytest.raises(ValueError):  # other errors are not retried
        run_with_render_retries(lambda attempt: int("x"), lambda: calls.append("never"), retries=3)
