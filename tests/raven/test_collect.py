"""collect -> dataset -> SequenceDataset round trip, resumption, and discarding unsuccessful episodes."""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("robosuite")

from raven.data import EpisodeDataset, SequenceDataset  # noqa: E402
from raven.sim.collect import collect, existing_seeds  # noqa: E402

H = W = 32


@pytest.mark.slow
def test_collect_with_two_workers_round_trip_and_resume(tmp_path):
    out = tmp_path / "lift"
    result = collect("Lift", 2, out, workers=2, height=H, width=W, seed=10, progress=False)
    assert result.written == 2 and result.total == 2 and not result.failed_seeds
    assert existing_seeds(out) == {10, 11}

    with EpisodeDataset(out) as ds:
        assert len(ds) == 2
        assert ds.task == "Lift"
        assert set(ds.camera_names) == {"agentview", "robot0_eye_in_hand"}
        assert ds.camera_models == {"agentview": "pinhole", "robot0_eye_in_hand": "pinhole"}
        assert ds.robot_names == ["robot0"]
        for i in range(len(ds)):
            meta = ds.episode_metadata(i)
            assert meta["success"] is True and meta["seed"] in (10, 11)
            assert meta["env_args"]["env_name"] == "Lift" and meta["expert"] == "LiftExpert"
            ep = ds.load_episode(i)
            T = ep.num_steps
            assert T == meta["num_steps"] and 20 < T < 200
            wrist = ep.cameras["robot0_eye_in_hand"]
            agent = ep.cameras["agentview"]
            assert wrist.rgb.shape == (T, H, W, 3) and wrist.rgb.dtype == np.uint8
            np.testing.assert_allclose(agent.intrinsics[:, :2, 2], (W - 1) / 2)
            # the wrist camera moves with the arm, agentview does not
            assert np.ptp(wrist.extrinsics[:, :3, 3], axis=0).max() > 0.05
            assert np.ptp(agent.extrinsics, axis=0).max() < 1e-9
            # actions are absolute targets near the achieved poses; the gripper closes during the episode
            act = ep.actions["robot0"]
            assert np.linalg.norm(act.target_pos - ep.robots["robot0"].eef_pos, axis=1).max() < 0.1
            assert set(np.unique(act.gripper)) == {-1.0, 1.0}

    samples = SequenceDataset(out, obs_steps=2, action_steps=16, crop=(28, 28), train=True)
    assert len(samples) > 0
    item = samples[len(samples) // 2]
    cam = item["obs"]["cameras"]["agentview"]
    assert tuple(cam["rgb"].shape) == (2, 3, 28, 28)
    assert tuple(cam["intrinsics"].shape) == (2, 3, 3) and tuple(cam["extrinsics"].shape) == (2, 4, 4)
    assert tuple(item["action"]["robot0"]["target_pos"].shape) == (16, 3)
    assert tuple(item["action_is_pad"].shape) == (16,)

    # resume: the seeds already there are skipped; asking for one more writes exactly one more
    again = collect("Lift", 2, out, workers=0, height=H, width=W, seed=10, progress=False)
    assert again.written == 0 and again.total == 2
    more = collect("Lift", 3, out, workers=0, height=H, width=W, seed=10, progress=False)
    assert more.written == 1 and more.total == 3 and more.skipped == 2
    assert existing_seeds(out) == {10, 11, 12}


def test_unsuccessful_episodes_are_discarded(tmp_path):
    out = tmp_path / "short"
    # 3 steps are far too few to lift the cube: every episode fails and nothing is written
    result = collect("Lift", 1, out, workers=0, height=H, width=W, horizon=3, max_attempts=2, progress=False)
    assert result.written == 0 and result.failed_seeds == [0, 1]
    assert existing_seeds(out) == set()
    assert os.listdir(out / "episodes") == []


def test_collect_rejects_a_mismatched_dataset(tmp_path):
    out = tmp_path / "lift"
    collect("Lift", 1, out, workers=0, height=H, width=W, progress=False)
    with pytest.raises(ValueError, match="height/width"):
        collect("Lift", 2, out, workers=0, height=H + 8, width=W, progress=False)
    with pytest.raises(ValueError, match="cameras"):
        collect("Lift", 2, out, workers=0, height=H, width=W, cameras=["agentview"], progress=False)
    with pytest.raises(ValueError, match="episodes"):
        collect("Lift", 0, out, progress=False)
    with pytest.raises(ValueError, match="task"):
        collect("Nope", 1, out, progress=False)


def test_a_worker_that_cannot_build_its_environment_fails_the_collection(tmp_path):
    """The error of a worker's environment reaches the caller (a pool initializer failure would respawn
    workers forever and hang the collection)."""
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[2] / "examples" / "raven" / "collect.py"
    proc = subprocess.run([sys.executable, str(script), "--task", "Lift", "--episodes", "1", "--out", str(tmp_path / "x"),
                           "--workers", "1", "--cameras", "no_such_camera", "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert "no_such_camera" in proc.stderr


@pytest.mark.parametrize("task", ["Lift", "Stack", "PickPlaceCan", "NutAssemblySquare", "TwoArmLift"])
def test_every_task_has_a_work_surface_for_the_viewpoint_pivot(task):
    from raven.sim.env import make
    from raven.sim.viewpoint import agentview_perturber, work_surface_height

    env = make(task, render=False, seed=0)
    try:
        env.reset(seed=0)
        height = work_surface_height(env.env)
        assert 0.5 < height < 1.2  # the table top or the bins, about 0.8 m above the floor
        perturber = agentview_perturber(env)
        assert abs(perturber.pivot[2] - height) < 1e-9
        yaw, pitch = perturber.perturb(env.sim, np.random.default_rng(0))
        assert abs(yaw) <= np.deg2rad(40) + 1e-12 and abs(pitch) <= np.deg2rad(20) + 1e-12
    finally:
        env.close()
    with pytest.raises(ValueError, match="robosuite_env"):
        work_surface_height(object())


def test_a_seed_claimed_by_another_collection_is_not_collected_twice(tmp_path):
    """Two collections into one directory (issue 18, case 4): a seed another live process claimed is skipped, and
    the final count is read from the disk."""
    from raven.data import DatasetWriter
    from raven.sim.collect import seed_key

    out = tmp_path / "shared"
    first = collect("Lift", 1, out, workers=0, height=H, width=W, seed=10, progress=False)
    assert first.written == 1 and existing_seeds(out) == {10}
    other = DatasetWriter(out)  # "another collection" (this process stands in for it) is running seed 11
    assert other.claim(seed_key(11))
    second = collect("Lift", 2, out, workers=0, height=H, width=W, seed=10, progress=False)
    assert existing_seeds(out) == {10, 12} and second.written == 1 and second.skipped == 2  # 10 present, 11 claimed
    assert second.total == 2
    keys = DatasetWriter(out).episode_keys()
    assert keys == {"seed:10", "seed:12"}


def _break_first_env(monkeypatch, *, always: bool = False) -> list[tuple[int, object]]:
    """Make ``run_episode`` raise :class:`RenderError` after a few recorded steps of seed 10 in the first
    environment built (or in every one with ``always``), as a broken EGL context does; returns the
    ``(seed, env)`` of every episode started (the environments kept: no id is reused)."""
    import raven.sim.experts as experts
    from raven.sim.cameras import RenderError

    real_run_episode = experts.run_episode
    started: list[tuple[int, object]] = []

    def flaky_run_episode(env, seed, *, on_step=None, **kwargs):
        started.append((seed, env))
        broken = seed == 10 and (always or all(e is env for _, e in started))

        def step(obs, action):
            on_step(obs, action)
            if broken and step.count == 3:
                raise RenderError("camera 'agentview': 4 rendered frames in a row were corrupted (test)")
            step.count += 1

        step.count = 0
        return real_run_episode(env, seed, on_step=step, **kwargs)

    monkeypatch.setattr(experts, "run_episode", flaky_run_episode)
    return started


def test_an_episode_whose_frames_cannot_be_rendered_is_collected_again_in_a_rebuilt_environment(tmp_path, monkeypatch):
    started = _break_first_env(monkeypatch)
    out = tmp_path / "lift"
    result = collect("Lift", 2, out, workers=0, height=H, width=W, seed=10, progress=False, render_retries=1)
    assert result.written == 2 and existing_seeds(out) == {10, 11}
    assert [s for s, _ in started] == [10, 10, 11]
    assert started[0][1] is not started[1][1] and started[1][1] is started[2][1]  # the rerun ran in a new environment, which stayed
    assert [(o.seed, o.render_retries) for o in result.outcomes] == [(10, 1), (11, 0)]
    with EpisodeDataset(out) as ds:
        metas = {ds.episode_metadata(i)["seed"]: ds.episode_metadata(i) for i in range(len(ds))}
        assert metas[10]["render_retries"] == 1 and "render_retries" not in metas[11]
        steps = {ds.episode_metadata(i)["seed"]: ds.load_episode(i).num_steps for i in range(len(ds))}
        assert steps[10] == metas[10]["num_steps"] > 3  # the whole rerun, not the discarded partial episode


def test_an_episode_that_never_renders_fails_the_collection_after_its_retries(tmp_path, monkeypatch):
    from raven.sim.cameras import RenderError

    started = _break_first_env(monkeypatch, always=True)
    out = tmp_path / "lift"
    with pytest.raises(RenderError, match=r"^seed 10, in 3 environments: .*corrupted"):
        collect("Lift", 1, out, workers=0, height=H, width=W, seed=10, progress=False, render_retries=2)
    assert [s for s, _ in started] == [10, 10, 10]
    assert len({id(e) for _, e in started}) == 3  # three environments, all alive in `started`
    assert existing_seeds(out) == set()  # nothing of the broken episode was kept
    with pytest.raises(ValueError, match="render_retries"):
        collect("Lift", 1, out, workers=0, render_retries=-1, progress=False)


def test_collect_with_action_noise_records_it_and_refuses_to_mix_it(tmp_path):
    import json

    from raven.sim.action_noise import ActionNoise

    out = tmp_path / "lift-noise"
    noise = ActionNoise(pos_std=0.004, rot_std=0.03, correlation_steps=10)
    result = collect("Lift", 1, out, workers=0, height=H, width=W, seed=3, progress=False, action_noise=noise)
    assert result.written == 1
    meta = json.loads((out / "meta.json").read_text())
    assert meta["metadata"]["action_noise"] == noise.to_dict()
    with EpisodeDataset(out) as ds:
        assert ds.episode_metadata(0)["action_noise"] == noise.to_dict()
    with pytest.raises(ValueError, match="action_noise"):
        collect("Lift", 2, out, workers=0, height=H, width=W, seed=3, progress=False)
    with pytest.raises(ValueError, match="action_noise"):
        collect("Lift", 2, out, workers=0, height=H, width=W, seed=3, progress=False,
                action_noise=ActionNoise(pos_std=0.008))
    with pytest.raises(TypeError, match="action_noise"):
        collect("Lift", 2, tmp_path / "other", workers=0, height=H, width=W, progress=False, action_noise={"pos_std": 1})


def test_a_disturbed_dataset_records_how_its_expert_arrives_and_an_older_one_is_not_appended_to(tmp_path):
    import json

    from raven.sim.action_noise import ActionNoise
    from raven.sim.collect import EXPERT_ARRIVAL

    noise = ActionNoise(pos_std=0.004, rot_std=0.03, correlation_steps=10)
    out = tmp_path / "lift-noise"
    collect("Lift", 1, out, workers=0, height=H, width=W, seed=3, progress=False, action_noise=noise)
    meta_path = out / "meta.json"
    meta = json.loads(meta_path.read_text())
    assert meta["metadata"]["expert_arrival"] == EXPERT_ARRIVAL
    with EpisodeDataset(out) as ds:
        assert ds.episode_metadata(0)["expert_arrival"] == EXPERT_ARRIVAL
    # the same collection resumes (the seed is there: nothing to do)
    assert collect("Lift", 1, out, workers=0, height=H, width=W, seed=3, progress=False, action_noise=noise).written == 0
    # a disturbed dataset from before (no expert_arrival) is not appended to, and the error names out
    del meta["metadata"]["expert_arrival"]
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="out: .*undisturbed goal"):
        collect("Lift", 2, out, workers=0, height=H, width=W, seed=3, progress=False, action_noise=noise)
    # undisturbed datasets carry no such entry
    clean = tmp_path / "lift"
    collect("Lift", 1, clean, workers=0, height=H, width=W, seed=3, progress=False)
    assert "expert_arrival" not in json.loads((clean / "meta.json").read_text())["metadata"]
