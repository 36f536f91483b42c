"""Training: overfitting, checkpoints (save -> load, kill -> resume), DDP with two CPU processes."""

from __future__ import annotations

import csv
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from raven.checkpoint import latest_checkpoint, load_model, load_policy, save_model
from raven.config import Config, apply_overrides, preset
from raven.data import SequenceDataset
from raven.model import RavenModel, fit_normalizer
from raven.synthetic import make_episode, write_synthetic_dataset
from raven.training import EMA, cosine_with_warmup, describe_dataset, train

ROOT = Path(__file__).resolve().parents[2]
TRAIN_PY = ROOT / "examples" / "raven" / "train.py"

# a tiny network on 40 x 40 synthetic frames cropped to 36 x 36 (3 x 3 cells per camera)
TINY = [
    "--model.backbone_widths", "8,8,16,16", "--model.feature_type", "8s+4v+4p", "--model.num_heads", "2",
    "--model.encoder_blocks", "1", "--model.decoder_blocks", "1", "--model.time_embedding_dim", "16",
    "--model.crop_size", "36", "--train.threads", "1", "--train.progress", "false",
]  # fmt: skip


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/raven/conftest.py


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Two scripted episodes of the synthetic reach task, written with raven.data.DatasetWriter."""
    root = tmp_path_factory.mktemp("synthetic") / "reach"
    return write_synthetic_dataset(root, episodes=2, steps=16, size=40, seed=3)


def tiny_config(dataset: Path, runs: Path, *extra: str) -> Config:
    cfg = preset("cpu-small")
    cfg.data.dataset = str(dataset)
    apply_overrides(cfg, TINY + ["--train.runs_dir", str(runs), *extra])
    return cfg


def read_metrics(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


# -- pieces ---------------------------------------------------------------------------------------
def test_cosine_schedule_with_warmup():
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.AdamW([p], lr=1.0)
    sched = cosine_with_warmup(opt, warmup_steps=10, total_steps=110)
    lrs = []
    for _ in range(110):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert lrs[60] == pytest.approx(0.5, abs=0.02) and lrs[-1] < 0.01
    assert all(b <= a + 1e-12 for a, b in zip(lrs[9:], lrs[10:]))


def test_ema_follows_diffusion_policy_schedule():
    net = torch.nn.Linear(2, 1)
    ema = EMA(net, power=0.75, max_decay=0.9999)
    assert ema.decay(0) == 0.0 and ema.decay(10_000) == pytest.approx(1 - 10_001**-0.75)
    assert ema.decay(10**9) == 0.9999
    with torch.no_grad():
        net.weight.fill_(1.0)
    ema.update(net)  # decay 0: a copy
    torch.testing.assert_close(ema.averaged.weight, net.weight)
    with torch.no_grad():
        net.weight.fill_(3.0)
    ema.update(net)  # decay 1 - 2^-0.75
    d = 1 - 2**-0.75
    torch.testing.assert_close(ema.averaged.weight, torch.full_like(net.weight, d * 1.0 + (1 - d) * 3.0))
    fixed = EMA(net, decay=0.5)
    assert fixed.decay(0) == 0.5
    with pytest.raises(ValueError, match="decay"):
        EMA(net, decay=1.5)


def test_config_json_round_trip_and_overrides():
    cfg = preset("paper")
    assert (cfg.model.feature_type, cfg.model.num_heads, cfg.model.encoder_blocks, cfg.model.decoder_blocks) == (
        "64s+64v+64p", 8, 2, 4)
    assert (cfg.train.batch_size, cfg.model.crop_size, cfg.flow.num_steps, cfg.flow.exp_scale) == (64, 76, 10, 4.0)
    apply_overrides(cfg, ["--train.lr", "3e-4", "model.num_heads=4", "--model.backbone_widths", "32,64,128,256",
                          "--train.ema", "false", "--model.pretrained_backbone", "/x/resnet18.pth"])
    assert cfg.train.lr == 3e-4 and cfg.model.num_heads == 4 and cfg.model.backbone_widths == (32, 64, 128, 256)
    assert cfg.train.ema is False and cfg.model.pretrained_backbone == "/x/resnet18.pth"
    assert Config.from_json(cfg.to_json()) == cfg
    with pytest.raises(ValueError, match="unknown field"):
        apply_overrides(cfg, ["--train.learning_rate", "1"])
    with pytest.raises(ValueError, match="integer"):
        apply_overrides(cfg, ["--model.num_heads", "four"])
    with pytest.raises(ValueError, match="preset"):
        preset("gpu-huge")


# -- save -> load ---------------------------------------------------------------------------------
def test_save_load_gives_identical_predictions(dataset, tmp_path):
    cfg = tiny_config(dataset, tmp_path)
    ds = SequenceDataset(dataset, crop=36, train=False, obs_steps=cfg.model.n_obs_steps)
    describe_dataset(cfg, ds)
    torch.manual_seed(0)
    model = RavenModel(cfg).eval()
    fit_normalizer(model, ds)
    save_model(tmp_path / "ckpt", model.state_dict(), cfg)
    loaded, loaded_cfg = load_model(tmp_path / "ckpt")
    assert loaded_cfg == cfg
    for k, v in model.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k]), k
    batch = torch.utils.data.default_collate([ds[i] for i in (0, 7, 15)])
    noise = torch.randn(model.noise_shape(3))
    assert torch.equal(model.sample(batch["obs"], noise=noise), loaded.sample(batch["obs"], noise=noise))

    # the policy from a checkpoint directory: deterministic with fixed noise, same as the model
    policy = load_policy(tmp_path / "ckpt")
    obs, _ = make_episode(np.random.default_rng(0), size=40)
    policy.reset()
    a = policy.predict_action_chunk(obs[0], noise=noise[:1])
    policy.reset()
    b = policy.predict_action_chunk(obs[0], noise=noise[:1])
    for arm in a:
        for k in a[arm]:
            assert (a[arm][k] == b[arm][k]).all()


def untrained_checkpoint(dataset: Path, tmp_path: Path) -> Path:
    """A tiny untrained RAVEN model with fitted normalization and a two-step history (the paper's; cpu-small
    has one), saved to ``tmp_path / "ckpt"``."""
    cfg = tiny_config(dataset, tmp_path, "model.n_obs_steps=2")
    ds = SequenceDataset(dataset, crop=36, train=False, obs_steps=2)
    describe_dataset(cfg, ds)
    model = RavenModel(cfg)
    fit_normalizer(model, ds)
    save_model(tmp_path / "ckpt", model.state_dict(), cfg)
    return tmp_path / "ckpt"


def test_policy_executes_the_first_8_of_16_and_keeps_a_two_step_history(dataset, tmp_path):
    policy = load_policy(untrained_checkpoint(dataset, tmp_path))
    chunks, histories = [], []
    predict = policy._predict

    def counting_predict(noise):
        histories.append(policy.history_batch())
        chunks.append(predict(noise))
        return chunks[-1]

    policy._predict = counting_predict
    obs, _ = make_episode(np.random.default_rng(1), size=40)
    policy.reset()
    actions = [policy.select_action(obs[t]) for t in range(17)]
    assert len(chunks) == 3  # predictions at steps 0, 8 and 16
    for t, a in enumerate(actions):
        chunk, k = chunks[t // 8], t % 8
        assert a["robot0"]["target_pos"].shape == (3,) and a["robot0"]["gripper"].shape == (1,)
        np.testing.assert_array_equal(a["robot0"]["target_pos"], chunk["robot0"]["target_pos"][k])
        np.testing.assert_array_equal(a["robot0"]["target_quat_wxyz"], chunk["robot0"]["target_quat_wxyz"][k])
    # after reset the first observation fills the history; later the last two steps are used
    first = histories[0]["robots"]["robot0"]["eef_pos"][0]
    torch.testing.assert_close(first[0], first[1])
    second = histories[1]["robots"]["robot0"]["eef_pos"][0].numpy()
    np.testing.assert_allclose(second, np.stack([obs[7]["robots"]["robot0"]["eef_pos"], obs[8]["robots"]["robot0"]["eef_pos"]]))
    assert histories[0]["cameras"]["agentview"]["rgb"].shape == (1, 2, 3, 36, 36)  # centre crop 40 -> 36
    with pytest.raises(ValueError, match="cameras"):
        policy.select_action({"cameras": {}, "robots": obs[0]["robots"]})


def test_policy_ensembles_the_chunks_that_cover_a_step(dataset, tmp_path):
    """model.chunk_blending=ensemble (an inference override): a chunk every n_action_steps steps, and each step's
    position and gripper the exp(-k i)-weighted mean of every chunk covering it (i = 0 the oldest); a unit
    quaternion between the chunks' rotations; every observation read with n_action_steps=1."""
    k = 0.5
    policy = load_policy(untrained_checkpoint(dataset, tmp_path),
                         overrides=["model.chunk_blending=ensemble", f"model.ensemble_decay={k}", "model.n_action_steps=4"])
    assert (policy.blending, policy.n_action_steps) == ("ensemble", 4)
    chunks, predict = [], policy._predict
    policy._predict = lambda noise: chunks.append(predict(noise)) or chunks[-1]
    obs, _ = make_episode(np.random.default_rng(3), size=40)
    policy.reset()
    actions = [policy.select_action(obs[t]) for t in range(20)]
    assert len(chunks) == 5  # predictions at steps 0, 4, 8, 12, 16
    for t, action in enumerate(actions):
        live = [(i, chunk) for i, chunk in enumerate(chunks) if 4 * i <= t < 4 * i + 16]  # oldest first
        w = np.exp(-k * np.arange(len(live)))
        w = w / w.sum()
        arm = action["robot0"]
        for f in ("target_pos", "gripper"):
            expected = sum(wi * chunk["robot0"][f][t - 4 * i] for wi, (i, chunk) in zip(w, live))
            np.testing.assert_allclose(arm[f], expected, rtol=0, atol=1e-12, err_msg=f"step {t}, {f}")
        assert np.linalg.norm(arm["target_quat_wxyz"]) == pytest.approx(1.0, abs=1e-6)  # float32 network
        if len(live) == 1:  # the first chunk alone: its own step, exactly
            np.testing.assert_array_equal(arm["target_quat_wxyz"], chunks[0]["robot0"]["target_quat_wxyz"][t])
    policy.reset()  # forgets the chunks: the next step is the new first chunk's own
    first = policy.select_action(obs[0])
    np.testing.assert_array_equal(first["robot0"]["target_pos"], chunks[-1]["robot0"]["target_pos"][0])

    every_step = load_policy(untrained_checkpoint(dataset, tmp_path / "b"),
                             overrides=["model.chunk_blending=ensemble", "model.n_action_steps=1"])
    every_step.reset()
    for t in range(3):
        assert every_step.needs_frames()  # a prediction per step reads every observation
        every_step.select_action(obs[t])
    with pytest.raises(ValueError, match="model.chunk_blending"):
        load_policy(untrained_checkpoint(dataset, tmp_path / "c"), overrides=["model.chunk_blending=average"])


def test_policy_reads_frames_only_when_a_prediction_needs_them(dataset, tmp_path):
    """needs_frames() is True exactly for the To = 2 observations before each prediction; the others may come
    without rgb and give the same actions; a prediction from a history without frames is refused by name."""
    ckpt = untrained_checkpoint(dataset, tmp_path)
    obs, _ = make_episode(np.random.default_rng(2), size=40)

    def strip(o):
        return {"cameras": {c: {k: v for k, v in cam.items() if k != "rgb"} for c, cam in o["cameras"].items()},
                "robots": o["robots"]}

    def rollout(lazy):
        policy = load_policy(ckpt)
        policy.reset()
        policy.generator = torch.Generator().manual_seed(0)
        needed, actions = [], []
        for t in range(18):
            needed.append(policy.needs_frames())
            actions.append(policy.select_action(obs[t] if needed[-1] or not lazy else strip(obs[t])))
        return needed, actions

    needed, full = rollout(lazy=False)
    assert [t for t, n in enumerate(needed) if n] == [0, 7, 8, 15, 16]  # predictions at 0, 8, 16 read t-1 and t
    _, lazy = rollout(lazy=True)
    for a, b in zip(full, lazy):
        np.testing.assert_array_equal(a["robot0"]["target_pos"], b["robot0"]["target_pos"])

    policy = load_policy(ckpt)
    policy.reset()
    policy.select_action(obs[0])
    policy.select_action(strip(obs[1]))  # not needed: a placeholder
    with pytest.raises(ValueError, match="without 'rgb' frames"):
        policy.predict_action_chunk(obs[2])
    policy.reset()
    with pytest.raises(ValueError, match="no 'rgb' frame"):
        policy.select_action(strip(obs[0]))  # the first observation is always read

def test_two_arm_dataset_trains_and_deploys(tmp_path):
    """Two arms end to end: both arms' actions are learned and returned by the policy."""
    data = write_synthetic_dataset(tmp_path / "two_arms", episodes=2, steps=8, size=40, num_arms=2, seed=5)
    cfg = tiny_config(data, tmp_path, "--train.steps", "3", "--train.batch_size", "4", "--train.run_name", "two",
                      "--train.checkpoint_every", "3", "--train.val_every", "3")
    run_dir = train(cfg)
    assert cfg.model.robots == ("robot0", "robot1") and cfg.model.gripper_dims == (2, 2)
    rows = read_metrics(run_dir)
    assert all(np.isfinite(float(r["loss"])) for r in rows if r["loss"])
    cfg.train.resume = False  # starting over in a directory with checkpoints would mix two runs
    with pytest.raises(ValueError, match="train.resume"):
        train(cfg)
    policy = load_policy(run_dir)
    obs, _ = make_episode(np.random.default_rng(0), num_arms=2, size=40)
    policy.reset()
    action = policy.select_action(obs[0])
    assert set(action) == {"robot0", "robot1"}
    assert all(np.isfinite(v).all() for arm in action.values() for v in arm.values())


# -- overfitting ----------------------------------------------------------------------------------
@pytest.mark.slow
def test_overfits_a_small_synthetic_dataset(dataset, tmp_path):
    """On 2 episodes the flow-matching loss falls at least tenfold.

    Measured as train.py's evaluation loss (fixed noise and times, all 32 training samples with the
    centre crop, EMA weights) at step 0 (the untrained network) and after 400 steps.
    """
    cfg = tiny_config(dataset, tmp_path, "--model.feature_type", "16s+8v+8p", "--model.decoder_blocks", "2",
                      "--train.steps", "400", "--train.lr", "3e-3", "--train.warmup_steps", "20",
                      "--train.batch_size", "8", "--train.log_every", "50", "--train.checkpoint_every", "400",
                      "--train.val_every", "200", "--train.val_batches", "4", "--train.run_name", "overfit")
    train_set = SequenceDataset(dataset, crop=36, train=True, obs_steps=cfg.model.n_obs_steps)
    eval_set = SequenceDataset(dataset, crop=36, train=False, obs_steps=cfg.model.n_obs_steps)
    run_dir = train(cfg, train_set=train_set, val_set=eval_set)
    rows = read_metrics(run_dir)
    val = [(int(r["step"]), float(r["val_loss"])) for r in rows if r["val_loss"]]
    assert [s for s, _ in val] == [0, 200, 400]
    first, last = val[0][1], val[-1][1]
    assert first / last >= 10, f"loss fell only {first / last:.1f}x ({first:.3f} -> {last:.3f})"
    # the sampled targets: far better than holding still (which the untrained network is not)
    err = [float(r["val_pos_error"]) for r in rows if r["val_pos_error"]]
    hold = float(rows[0]["val_pos_error_hold"])
    assert len(err) == 3 and err[-1] < 0.5 * hold < err[0], (err, hold)
    train_losses = [float(r["loss"]) for r in rows if r["loss"]]
    assert train_losses[-1] < train_losses[0] / 4
    assert (run_dir / "loss.png").stat().st_size > 1000
    assert latest_checkpoint(run_dir).name == "step_00000400"


# -- kill -> resume -------------------------------------------------------------------------------
def _train_cmd(dataset: Path, runs: Path, name: str, steps: int) -> list[str]:
    return [sys.executable, str(TRAIN_PY), "--dataset", str(dataset), "--preset", "cpu-small", *TINY,
            "--train.runs_dir", str(runs), "--train.run_name", name, "--train.steps", str(steps),
            "--train.batch_size", "4", "--train.checkpoint_every", "5", "--train.log_every", "5",
            "--train.val_every", "10", "--train.warmup_steps", "5", "--train.keep_checkpoints", "0"]  # fmt: skip


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["OMP_NUM_THREADS"] = "1"
    return env


@pytest.mark.slow
def test_killed_run_resumes_with_same_step_optimizer_and_schedule(dataset, tmp_path):
    steps = 30
    # an uninterrupted reference run
    subprocess.run(_train_cmd(dataset, tmp_path, "reference", steps), env=_env(), check=True, capture_output=True)
    # the same run, killed (SIGKILL) once a middle checkpoint exists, then started again
    proc = subprocess.Popen(_train_cmd(dataset, tmp_path, "killed", steps), env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    ckpts = tmp_path / "killed" / "checkpoints"
    deadline = time.time() + 240
    while not (ckpts / "step_00000010").is_dir() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert latest_checkpoint(ckpts) is not None
    killed_at = int(latest_checkpoint(ckpts).name.split("_")[1])
    assert killed_at < steps, "the run finished before it could be killed"
    subprocess.run(_train_cmd(dataset, tmp_path, "killed", steps), env=_env(), check=True, capture_output=True)

    from safetensors.torch import load_file

    ref = tmp_path / "reference" / "checkpoints" / f"step_{steps:08d}"
    res = ckpts / f"step_{steps:08d}"
    w_ref, w_res = load_file(str(ref / "train_weights.safetensors")), load_file(str(res / "train_weights.safetensors"))
    for k in w_ref:
        torch.testing.assert_close(w_res[k], w_ref[k], atol=1e-6, rtol=1e-5, msg=k)
    s_ref = torch.load(ref / "training_state.pt", weights_only=False)
    s_res = torch.load(res / "training_state.pt", weights_only=False)
    assert s_res["step"] == s_ref["step"] == steps
    assert s_res["scheduler"]["last_epoch"] == s_ref["scheduler"]["last_epoch"] == steps
    assert s_res["scheduler"]["_last_lr"] == pytest.approx(s_ref["scheduler"]["_last_lr"])
    assert s_res["ema"]["num_updates"] == s_ref["ema"]["num_updates"] == steps
    for pid, st in s_ref["optimizer"]["state"].items():
        assert float(s_res["optimizer"]["state"][pid]["step"]) == float(st["step"]) == steps
        torch.testing.assert_close(s_res["optimizer"]["state"][pid]["exp_avg_sq"], st["exp_avg_sq"], atol=1e-8, rtol=1e-4)
    logged = [int(r["step"]) for r in read_metrics(tmp_path / "killed")]
    assert logged == sorted(set(logged)) and logged[-1] == steps  # no duplicated rows after the resume
    assert not [p for p in ckpts.iterdir() if p.name.startswith(".")]  # no half-written checkpoint left


# -- DDP ------------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_torchrun_two_cpu_processes(dataset, tmp_path):
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(_free_port()), str(TRAIN_PY), "--dataset", str(dataset), *TINY,
           "--train.runs_dir", str(tmp_path), "--train.run_name", "ddp", "--train.steps", "6", "--train.batch_size", "8",
           "--train.checkpoint_every", "3", "--train.log_every", "1", "--train.val_every", "3", "--train.device", "cpu"]
    out = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    run = tmp_path / "ddp"
    state = torch.load(latest_checkpoint(run) / "training_state.pt", weights_only=False)
    assert state["world_size"] == 2 and state["step"] == 6
    assert [int(r["step"]) for r in read_metrics(run)] == [0, 1, 2, 3, 4, 5, 6]  # one writer: rank 0
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["latest.json", "step_00000003", "step_00000006"]
    assert json.loads((run / "checkpoints" / "latest.json").read_text())["step"] == 6
    policy = load_policy(run)
    assert policy.config.model.robots == ("robot0",)


@pytest.mark.slow
def test_torchrun_ranks_stop_together_when_the_time_budget_is_spent(dataset, tmp_path):
    """With train.max_minutes the ranks follow rank 0's clock: a rank stopping alone would leave the other
    waiting in its gradient all-reduce until the timeout."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(_free_port()), str(TRAIN_PY), "--dataset", str(dataset), *TINY,
           "--train.runs_dir", str(tmp_path), "--train.run_name", "ddp", "--train.steps", "100000",
           "--train.max_minutes", "0.01", "--train.batch_size", "8", "--train.checkpoint_every", "100000",
           "--train.log_every", "1", "--train.val_every", "100000", "--train.device", "cpu"]
    out = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    record = json.loads((tmp_path / "ddp" / "run.json").read_text())
    assert record["stopped"] == "time" and 1 <= record["step"] < 100000
    state = torch.load(latest_checkpoint(tmp_path / "ddp") / "training_state.pt", weights_only=False)
    assert state["world_size"] == 2 and state["step"] == record["step"]


def test_a_crop_far_smaller_than_the_frames_is_warned_about(dataset: Path, tmp_path: Path):
    """A preset's 76-pixel crop left on 128 x 128 frames trains consistently but sees a third of the scene: warned,
    with the crop to set; the presets' own crop of 84 x 84 frames is not. build_datasets warns from the frames the
    crop is cut from, after ``data.resize``."""
    import warnings

    from raven.training import build_datasets, warn_small_crop

    with pytest.warns(UserWarning, match=r"model.crop_size=76 .* 'agentview'.* 128 x 128 .*model.crop_size=115"):
        warn_small_crop((76, 76), {"agentview": (128, 128)})
    with pytest.warns(UserWarning, match="crop_size=60,76"):
        warn_small_crop((60, 76), {"agentview": (84, 84)})
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warn_small_crop((76, 76), {"agentview": (84, 84), "wrist": (84, 84)})
        warn_small_crop((116, 116), {"agentview": (128, 128)})
        warn_small_crop(None, {"agentview": (128, 128)})

    cfg = tiny_config(dataset, tmp_path, "--model.crop_size", "36")  # the synthetic frames are 40 x 40
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        build_datasets(cfg)
    cfg = tiny_config(dataset, tmp_path, "--model.crop_size", "36", "--data.resize", "64")  # 36 of 64
    with pytest.warns(UserWarning, match=r"64 x 64 .*model.crop_size=58"):
        build_datasets(cfg)
