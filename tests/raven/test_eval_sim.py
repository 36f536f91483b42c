"""Evaluation pieces that need robosuite: the world-frame wrapper on the simulator, the viewpoint
perturbation of a real camera, and an eval smoke test of a tiny policy (a few short episodes)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("robosuite")

from raven.sim.cameras import camera_extrinsics  # noqa: E402
from raven.sim.env import make  # noqa: E402
from raven.sim.viewpoint import CameraPerturber, ViewpointRange, orbit_pose  # noqa: E402
from raven.sim.world_frame import WorldFrameWrapper, random_world_transform  # noqa: E402

pytestmark = pytest.mark.sim
ROOT = Path(__file__).resolve().parents[2]


def _drive(env, obs, steps, offset):
    """A fixed open-loop motion: move the end effector by ``offset`` (in the frame of ``obs``) and back."""
    pos = obs["robots"]["robot0"]["eef_pos"].copy()
    quat = obs["robots"]["robot0"]["eef_quat_wxyz"].copy()
    states = []
    for k in range(steps):
        target = pos + offset * np.sin(np.pi * k / steps)
        obs, *_ = env.step({"robot0": {"target_pos": target, "target_quat_wxyz": quat, "gripper": np.array([1.0 if k > steps // 2 else -1.0])}})
        states.append(obs)
    return states


def test_world_frame_wrapper_is_the_identity_on_the_simulator():
    g = random_world_transform(np.random.default_rng(0), max_translation=2.0)
    plain = make("Lift", render=False, seed=0)
    wrapped = WorldFrameWrapper(make("Lift", render=False, seed=0), g=g)
    try:
        obs_plain = plain.reset(seed=3)
        obs_wrapped = wrapped.reset(seed=3)
        offset = np.array([0.05, -0.03, 0.04])
        states_plain = _drive(plain, obs_plain, 12, offset)
        # the same motion, expressed in the new world frame
        states_wrapped = _drive(wrapped, obs_wrapped, 12, g[:3, :3] @ offset)
        np.testing.assert_allclose(wrapped.env.get_sim_state(), plain.get_sim_state(), atol=1e-6)
        last_plain, last_wrapped = states_plain[-1], states_wrapped[-1]
        expected = g[:3, :3] @ last_plain["robots"]["robot0"]["eef_pos"] + g[:3, 3]
        np.testing.assert_allclose(last_wrapped["robots"]["robot0"]["eef_pos"], expected, atol=1e-6)
        for name, cam in last_wrapped["cameras"].items():
            np.testing.assert_allclose(cam["extrinsics"], g @ last_plain["cameras"][name]["extrinsics"], atol=1e-6)
    finally:
        plain.close()
        wrapped.close()


def test_viewpoint_perturbation_moves_the_reported_extrinsics():
    env = make("Lift", render=True, seed=0, height=32, width=32)
    try:
        env.reset(seed=0)
        perturber = CameraPerturber(env.sim, "agentview", ViewpointRange(), plane_height=float(env.env.table_offset[2]))
        yaw, pitch = perturber.perturb(env.sim, np.random.default_rng(5))
        obs = env.reset(seed=1)  # a soft reset keeps the moved camera
        expected = orbit_pose(perturber.original, perturber.pivot, yaw, pitch)
        np.testing.assert_allclose(obs["cameras"]["agentview"]["extrinsics"], expected, atol=1e-9)
        np.testing.assert_allclose(camera_extrinsics(env.sim, "agentview"), expected, atol=1e-9)
        perturber.restore(env.sim)
        np.testing.assert_allclose(camera_extrinsics(env.sim, "agentview"), perturber.original, atol=1e-9)
    finally:
        env.close()


@pytest.mark.slow
def test_eval_smoke_tiny_policy(tmp_path):
    """eval.py end to end on an untrained tiny RAVEN checkpoint: seeded episodes, JSON, a video."""
    import torch

    from raven.checkpoint import save_model
    from raven.config import preset
    from raven.model import RavenModel

    cfg = preset("cpu-small")
    cfg.model.cameras = ("agentview", "robot0_eye_in_hand")
    cfg.model.camera_models = ("pinhole", "pinhole")
    cfg.model.robots = ("robot0",)
    cfg.model.gripper_dims = (2,)
    cfg.model.crop_size = 28
    cfg.model.feature_type = "4s+4v+4p"
    cfg.model.num_heads = 2
    cfg.model.backbone_widths = (8, 8, 8, 8)
    torch.manual_seed(0)
    model = RavenModel(cfg)
    ckpt = tmp_path / "ckpt"
    save_model(ckpt, model.state_dict(), cfg)

    sys.path.insert(0, str(ROOT / "examples" / "raven"))
    import eval as eval_script  # examples/raven/eval.py

    out = tmp_path / "eval"
    payload = eval_script.main(["--checkpoint", str(ckpt), "--task", "Lift", "--episodes", "2", "--max-steps", "6",
                                "--workers", "1", "--height", "32", "--width", "32", "--videos", "1",
                                "--out", str(out), "--no-progress", "--world-frame"])
    saved = json.loads((out / "result.json").read_text())
    assert saved["success_rate"]["trials"] == 2
    assert [e["seed"] for e in saved["episodes"]] == [100_000, 100_001]
    assert all(e["steps"] == 6 for e in saved["episodes"])  # an untrained policy does not lift the cube
    assert payload["success_rate"] == saved["success_rate"]
    videos = list((out / "videos").glob("*.mp4"))
    assert len(videos) == 1 and videos[0].stat().st_size > 0


@pytest.mark.slow
def test_collect_with_viewpoint_perturbation_records_moved_cameras(tmp_path):
    from raven.data import EpisodeDataset
    from raven.sim.collect import collect

    out = tmp_path / "vp"
    result = collect("Lift", 2, out, workers=0, height=24, width=24, seed=7, progress=False, viewpoint=True)
    assert result.total == 2
    data = EpisodeDataset(out)
    poses = []
    for i in range(len(data)):
        meta = data.episode_metadata(i)
        assert abs(meta["viewpoint"]["yaw_deg"]) <= 40 and abs(meta["viewpoint"]["pitch_deg"]) <= 20
        extrinsics = data.read_camera_params(i)["agentview"]["extrinsics"]
        np.testing.assert_allclose(extrinsics[0], extrinsics[-1], atol=1e-12)  # fixed within an episode
        poses.append(extrinsics[0])
    assert np.abs(poses[0] - poses[1]).max() > 1e-3  # a new viewpoint per episode


@pytest.mark.slow
def test_experiment_runs_every_step_and_resumes(tmp_path):
    """experiment.py on a tiny grid: collection, two policies, three conditions, the table, the plot; a second
    run finds every step done and only rewrites the outputs."""
    sys.path.insert(0, str(ROOT / "examples" / "raven"))
    import experiment  # examples/raven/experiment.py

    argv = ["--tasks", "Lift", "--demos", "2", "--train-steps", "2", "--eval-episodes", "2", "--eval-max-steps", "8",
            "--videos", "0", "--workers", "1", "--jobs", "2", "--out", str(tmp_path)]
    experiment.main(argv)
    saved = json.loads((tmp_path / "results.json").read_text())
    cells = {(r["policy"], r["condition"]) for r in saved["results"]}
    assert cells == {(p, c) for p in ("raven", "diffpo") for c in ("nominal", "viewpoint", "world-frame")}
    assert all(r["trials"] == 2 and r["successes"] == 0 for r in saved["results"])  # 2 training steps lift nothing
    table = (tmp_path / "results.md").read_text()
    assert "| Lift | 2 |" in table and "raven world-frame" in table and "wall time" in table
    # every training's last validation, beside standing still (the same validation samples for both policies)
    heldout = {(h["policy"], h["data"]): h for h in saved["heldout"]}
    assert set(heldout) == {(p, d) for p in ("raven", "diffpo") for d in ("nominal", "viewpoint")}
    for data in ("nominal", "viewpoint"):
        assert heldout["raven", data]["pos_error_hold"] == heldout["diffpo", data]["pos_error_hold"] > 0
    assert "| Lift | nominal | 2 |" in table and "| Lift | viewpoint | 2 |" in table and "stand still" in table
    assert (tmp_path / "results.png").stat().st_size > 0
    for data in ("Lift", "Lift-viewpoint"):
        assert len(list((tmp_path / "data" / data / "episodes").iterdir())) == 2
    experiment.main(argv)  # resumes: nothing is collected, trained or evaluated again
    again = json.loads((tmp_path / "results.json").read_text())
    assert set(again["seconds"]) == set(saved["seconds"])
    for step, seconds in saved["seconds"].items():  # step times are kept; only the dataset checks add a little
        if step.startswith(("train", "eval")):
            assert again["seconds"][step] == seconds
    assert again["results"] == saved["results"]


def test_experiment_refuses_viewpoint_tasks_outside_the_grid(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "examples" / "raven"))
    import experiment  # examples/raven/experiment.py

    with pytest.raises(SystemExit):
        experiment.main(["--tasks", "Lift", "--viewpoint-tasks", "Stack", "--out", str(tmp_path)])
    assert "--viewpoint-tasks: ['Stack'] are not in --tasks ['Lift']" in capsys.readouterr().err
    assert not (tmp_path / "data").exists()


def test_experiment_with_only_the_viewpoint_condition_collects_and_trains_only_viewpoint_data(tmp_path, monkeypatch):
    """``--conditions viewpoint``: no nominal demonstrations are collected and nothing is trained on them."""
    sys.path.insert(0, str(ROOT / "examples" / "raven"))
    import experiment  # examples/raven/experiment.py

    args = experiment.parse_args(["--tasks", "Stack", "--demos", "2", "--policies", "diffpo", "--conditions", "viewpoint",
                                  "--viewpoint-tasks", "Stack", "--train-steps", "5", "--out", str(tmp_path)])
    exp = experiment.Experiment(args)
    calls: list[tuple] = []
    monkeypatch.setattr(exp, "collect", lambda task, viewpoint: calls.append(("collect", task, viewpoint))
                        or tmp_path / "data" / f"{task}{'-viewpoint' if viewpoint else ''}")
    monkeypatch.setattr(exp, "train", lambda dataset, job: calls.append(("train", dataset.name, job.data))
                        or tmp_path / "runs" / job.policy)
    monkeypatch.setattr(exp, "evaluate", lambda run_dir, cell: calls.append(("evaluate", cell.condition)))
    monkeypatch.setattr(exp, "write", lambda: None)
    exp.run()
    assert calls == [("collect", "Stack", True), ("train", "Stack-viewpoint", "viewpoint"), ("evaluate", "viewpoint")]


def test_experiment_evaluates_a_finished_training_before_starting_the_next(tmp_path, monkeypatch):
    """A free slot takes a finished training's evaluations before the next training (its cells are in results.json
    while the rest train); a failed step stops the experiment with its error and nothing new starts."""
    sys.path.insert(0, str(ROOT / "examples" / "raven"))
    import experiment  # examples/raven/experiment.py

    args = experiment.parse_args(["--tasks", "Stack", "--demos", "2", "--policies", "raven", "bc", "--conditions",
                                  "nominal", "world-frame", "--train-steps", "5", "--jobs", "1", "--out", str(tmp_path)])
    exp = experiment.Experiment(args)
    calls: list[tuple] = []
    monkeypatch.setattr(exp, "collect", lambda task, viewpoint: tmp_path / "data" / task)

    def train(dataset, job):  # slow enough that every training is waiting when the first one ends
        calls.append(("train", job.policy))
        time.sleep(0.2)
        return tmp_path / job.policy

    monkeypatch.setattr(exp, "train", train)
    monkeypatch.setattr(exp, "evaluate", lambda run_dir, cell: calls.append(("evaluate", cell.policy, cell.condition)))
    monkeypatch.setattr(exp, "write", lambda: None)
    exp.run()
    assert calls == [("train", "raven"), ("evaluate", "raven", "nominal"), ("evaluate", "raven", "world-frame"),
                     ("train", "bc"), ("evaluate", "bc", "nominal"), ("evaluate", "bc", "world-frame")]

    calls.clear()

    def failing_evaluate(run_dir, cell):
        calls.append(("evaluate", cell.policy, cell.condition))
        raise RuntimeError("step eval failed (1); see its log")

    monkeypatch.setattr(exp, "evaluate", failing_evaluate)
    with pytest.raises(RuntimeError, match="step eval failed"):
        exp.run()
    assert calls == [("train", "raven"), ("evaluate", "raven", "nominal")]


def test_experiment_gives_each_policy_its_steps_and_overrides(tmp_path, monkeypatch):
    """--policy-steps and --policy-set reach only the named policy's train.py command, and the table says so."""
    sys.path.insert(0, str(ROOT / "examples" / "raven"))
    import experiment  # examples/raven/experiment.py

    args = experiment.parse_args(["--tasks", "Lift", "--demos", "2", "--policies", "raven", "bc", "--train-steps", "5",
                                  "--policy-steps", "bc=9", "--policy-set", "raven:flow.samples_per_observation=8",
                                  "bc:train.batch_size=64",
                                  "--out", str(tmp_path)])
    exp = experiment.Experiment(args)
    commands: dict[str, list[str]] = {}
    monkeypatch.setattr(exp, "_run", lambda name, cmd: commands.__setitem__(name, cmd))
    for policy in ("raven", "bc"):
        exp.train(tmp_path / "data" / "Lift", experiment.Training("Lift", 2, policy, "nominal"))
    raven, bc = commands["train-raven-Lift-2demos"], commands["train-bc-Lift-2demos"]
    assert "train.steps=5" in raven and "flow.samples_per_observation=8" in raven
    assert "train.steps=9" in bc and not any(c.startswith("flow.") for c in bc)
    assert bc.index("train.batch_size=64") > bc.index("train.batch_size=16")  # the policy's own batch size wins
    assert "raven 5 steps at batch 16 (flow.samples_per_observation=8); bc 9 steps at batch 64" in exp.table()


def test_experiment_gives_each_policy_the_same_minutes_and_reports_the_steps_reached(tmp_path, monkeypatch):
    """--train-minutes reaches every train.py command as train.max_minutes with the steps only a bound; a run
    that spent its minutes counts as finished (not trained again), and the table gives the steps it reached."""
    sys.path.insert(0, str(ROOT / "examples" / "raven"))
    import experiment  # examples/raven/experiment.py

    args = experiment.parse_args(["--tasks", "Lift", "--demos", "2", "--policies", "raven", "bc", "--train-minutes", "45",
                                  "--batch-size", "32", "--policy-set", "bc:train.batch_size=64", "--out", str(tmp_path)])
    exp = experiment.Experiment(args)
    commands: dict[str, list[str]] = {}
    reached = {"raven": 5200, "bc": 4900}

    def fake_train(name: str, cmd: list[str]) -> None:  # what train.py leaves when its minutes are spent
        commands[name] = cmd
        policy = name.split("-")[1]
        run_dir = tmp_path / "runs" / f"{policy}-Lift-2demos"
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "run.json").write_text(json.dumps({"status": "finished", "step": reached[policy],
                                                      "stopped": "time", "train_seconds": 45.02 * 60}))

    monkeypatch.setattr(exp, "_run", fake_train)
    for policy in ("raven", "bc"):
        exp.train(tmp_path / "data" / "Lift", experiment.Training("Lift", 2, policy, "nominal"))
    for cmd in commands.values():
        assert "train.max_minutes=45" in cmd and "train.steps=1000000" in cmd
    table = exp.table()
    assert "45 minutes of training per policy at batch 32 (bc at batch 64)" in table
    assert "| Lift | nominal | 2 | 5200 (45.0) | 4900 (45.0) |" in table
    commands.clear()
    for policy in ("raven", "bc"):  # spent: not trained again
        exp.train(tmp_path / "data" / "Lift", experiment.Training("Lift", 2, policy, "nominal"))
    assert not commands
    exp.write()
    trained = json.loads((tmp_path / "results.json").read_text())["trained"]
    assert {(t["policy"], t["steps"]) for t in trained} == {("raven", 5200), ("bc", 4900)}


def test_experiment_reuses_an_evaluation_only_when_it_is_the_one_it_would_run(tmp_path, monkeypatch):
    """A step limit from --eval-max-steps gets its own evaluation directory (an evaluation at the task's horizon
    does not stand in for it), and an evaluation already there made with other settings is refused, naming them."""
    sys.path.insert(0, str(ROOT / "examples" / "raven"))
    import experiment  # examples/raven/experiment.py

    def result(out: Path, **settings) -> None:
        out.mkdir(parents=True)
        base = {"episodes": 50, "base_seed": 100000, "max_steps": None, "height": 84, "width": 84,
                "viewpoint": False, "world_frame": False}
        (out / "result.json").write_text(json.dumps({"settings": {**base, **settings},
                                                     "episodes": [{"seed": 100000, "success": True}]}))

    run_dir = tmp_path / "runs" / "raven-NutAssemblySquare-2demos"
    cell = experiment.Cell("NutAssemblySquare", 2, "raven", "nominal")
    result(run_dir / "eval-NutAssemblySquare-nominal")  # at the task's horizon, 320 steps
    commands: dict[str, list[str]] = {}

    def fake_eval(name: str, cmd: list[str]) -> None:
        commands[name] = cmd
        result(Path(cmd[cmd.index("--out") + 1]), max_steps=400)

    for argv, directory in (([], "eval-NutAssemblySquare-nominal"),
                            (["--eval-max-steps", "benchmark"], "eval-NutAssemblySquare-nominal-400-steps")):
        exp = experiment.Experiment(experiment.parse_args(["--tasks", "NutAssemblySquare", "--eval-episodes", "50",
                                                           "--out", str(tmp_path), *argv]))
        assert exp.eval_dir(run_dir, cell) == run_dir / directory
        monkeypatch.setattr(exp, "_run", fake_eval)
        monkeypatch.setattr(exp, "write", lambda: None)
        exp.evaluate(run_dir, cell)
    assert list(commands) == ["eval-raven-NutAssemblySquare-2demos-nominal"]  # only the 400-step one ran
    cmd = commands["eval-raven-NutAssemblySquare-2demos-nominal"]
    assert cmd[cmd.index("--max-steps") + 1] == "benchmark"

    exp = experiment.Experiment(experiment.parse_args(["--tasks", "NutAssemblySquare", "--eval-episodes", "20",
                                                       "--eval-max-steps", "400", "--out", str(tmp_path)]))
    with pytest.raises(ValueError, match=r"evaluated with episodes=50 \(asked for 20\)"):
        exp.evaluate(run_dir, cell)
    with pytest.raises(ValueError, match=r"max_steps=320 \(asked for 400\).*--out"):
        exp.check_reused_eval(run_dir / "eval-NutAssemblySquare-nominal", cell)


@pytest.mark.parametrize("argv, message", [
    (["--train-minutes", "0"], "--train-minutes: expected a positive number of minutes"),
    (["--train-minutes", "nan"], "--train-minutes: expected a positive number of minutes"),
    (["--policy-steps", "bc=9"], "--policy-steps/--policy-set: ['bc'] are not in --policies"),
    (["--policy-steps", "raven=0"], "--policy-steps: expected at least 1 step per policy"),
    (["--policy-steps", "raven"], "expected POLICY=VALUE, got 'raven'"),
    (["--policy-steps", "nope=3"], "expected a registered policy"),
    (["--policy-steps", "raven=many"], "raven: expected an int value, got 'many'"),
    (["--policy-set", "raven=x"], "expected POLICY:VALUE, got 'raven=x'"),
])
def test_experiment_refuses_bad_policy_budgets(tmp_path, capsys, argv, message):
    sys.path.insert(0, str(ROOT / "examples" / "raven"))
    import experiment  # examples/raven/experiment.py

    with pytest.raises(SystemExit):
        experiment.parse_args(["--tasks", "Lift", "--policies", "raven", "--out", str(tmp_path)] + argv)
    assert message in capsys.readouterr().err
