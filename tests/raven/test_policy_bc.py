"""The bc floor: shapes, errors, statistics, and that it learns on a tiny synthetic set through train()."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from raven.checkpoint import load_policy
from raven.config import preset
from raven.data import EpisodeDataset, SequenceDataset
from raven.policies import build_model, get_policy
from raven.policies.bc import BCModel, ConvEncoder
from raven.policies.bc.model import random_shift
from raven.training import train


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/raven/conftest.py
DATASET_SEED = 2  # of the module's ``dataset`` fixture (tests/raven/conftest.py)


def tiny_config(dataset=None, num_arms=1):
    cfg = preset("cpu-small", policy="bc")
    cfg.bc.cnn_widths, cfg.bc.mlp_hidden = (8, 8, 16, 16), 32
    cfg.model.crop_size = 36
    if dataset is None:
        cfg.model.cameras, cfg.model.camera_models = ("front", "wrist"), ("pinhole", "pinhole")
        cfg.model.robots = tuple(f"robot{i}" for i in range(num_arms))
        cfg.model.gripper_dims = (2,) * num_arms
    else:
        cfg.data.dataset = str(dataset)
    return cfg


def random_batch(cfg, B=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    To, Ta, s = cfg.model.n_obs_steps, cfg.model.horizon, cfg.model.crop_size
    q = torch.randn(B, To, 4, generator=g)
    tq = torch.randn(B, Ta, 4, generator=g)
    obs = {"cameras": {c: {"rgb": torch.randint(0, 256, (B, To, 3, s, s), generator=g, dtype=torch.uint8)}
                       for c in cfg.model.cameras},
           "robots": {r: {"eef_pos": torch.randn(B, To, 3, generator=g), "eef_quat_wxyz": q / q.norm(dim=-1, keepdim=True),
                          "gripper": torch.rand(B, To, 2, generator=g)} for r in cfg.model.robots}}
    action = {r: {"target_pos": torch.randn(B, Ta, 3, generator=g), "target_quat_wxyz": tq / tq.norm(dim=-1, keepdim=True),
                  "gripper": torch.rand(B, Ta, 1, generator=g) * 2 - 1} for r in cfg.model.robots}
    return {"obs": obs, "action": action, "action_is_pad": torch.zeros(B, Ta, dtype=torch.bool)}


def test_registered_with_presets():
    spec = get_policy("bc")
    assert spec.model_cls is BCModel and spec.section == "bc"
    cfg = preset("cpu-small", policy="bc")
    assert cfg.policy == "bc"
    assert (cfg.train.steps, cfg.train.batch_size, cfg.train.lr, cfg.train.ema) == (1500, 64, 1e-3, False)
    assert len(cfg.bc.cnn_widths) == 4
    assert preset("paper", policy="bc").bc.cnn_widths == (64, 128, 256, 256)


@pytest.mark.parametrize("num_arms", [1, 2])
def test_shapes(num_arms):
    torch.manual_seed(0)
    cfg = tiny_config(num_arms=num_arms)
    model = build_model(cfg)
    batch = random_batch(cfg)
    losses = model.compute_loss(batch)
    assert set(losses) == {"loss", "loss_translation", "loss_rotation", "loss_gripper"}
    assert all(v.ndim == 0 and torch.isfinite(v) for v in losses.values())
    model.eval()
    out = model.predict_absolute(batch["obs"])
    assert set(out) == set(cfg.model.robots)
    for fields in out.values():
        assert fields["target_pos"].shape == (3, 16, 3) and fields["gripper"].shape == (3, 16, 1)
        torch.testing.assert_close(fields["target_quat_wxyz"].norm(dim=-1), torch.ones(3, 16))
    # deterministic at evaluation; the frames are used
    torch.testing.assert_close(model.predict_absolute(batch["obs"])["robot0"]["target_pos"], out["robot0"]["target_pos"])
    other = random_batch(cfg, seed=1)
    other["obs"]["robots"] = batch["obs"]["robots"]
    assert not torch.allclose(model.predict_absolute(other["obs"])["robot0"]["target_pos"], out["robot0"]["target_pos"])


def test_errors():
    cfg = tiny_config()
    cfg.model.cameras = ()
    with pytest.raises(ValueError, match="model.cameras"):
        BCModel(cfg)
    cfg = tiny_config()
    cfg.bc.shift_pad = -1
    with pytest.raises(ValueError, match="bc.shift_pad"):
        BCModel(cfg)
    model = BCModel(tiny_config())
    batch = random_batch(tiny_config())
    del batch["obs"]["cameras"]["wrist"]
    with pytest.raises(ValueError, match="cameras \\['wrist'\\] missing"):
        model.compute_loss(batch)
    batch = random_batch(tiny_config())
    batch["obs"]["cameras"]["front"]["rgb"] = batch["obs"]["cameras"]["front"]["rgb"][:, 0]
    with pytest.raises(ValueError, match="expected \\(B, To, 3, h, w\\)"):
        model.compute_loss(batch)
    with pytest.raises(ValueError, match="widths"):
        ConvEncoder(())


def test_random_shift_moves_content_within_the_pad():
    x = torch.zeros(4, 1, 12, 12)
    x[:, :, 6, 6] = 1.0
    y = random_shift(x, 2, generator=torch.Generator().manual_seed(0))
    assert y.shape == x.shape and torch.equal(random_shift(x, 0), x)
    for img in y[:, 0]:
        r, c = (img == 1.0).nonzero()[0].tolist()
        assert abs(r - 6) <= 2 and abs(c - 6) <= 2
    assert len({tuple((img == 1.0).nonzero()[0].tolist()) for img in y[:, 0]}) > 1


def test_statistics_standardise_the_targets(dataset):
    cfg = tiny_config(dataset)
    data = SequenceDataset(dataset, obs_steps=2, action_steps=16, crop=36)
    cfg.model.cameras, cfg.model.robots = tuple(data.camera_names), tuple(data.robot_names)
    cfg.model.gripper_dims = tuple(data.gripper_dims[r] for r in data.robot_names)
    model = build_model(cfg)
    get_policy("bc").fit(model, data, max_samples=0, seed=0)
    low = data.low_dim_arrays()["actions"][data.robot_names[0]]
    np.testing.assert_allclose(model.action_norm.mean[:3].numpy(), low["target_pos"].mean(0), rtol=1e-5, atol=1e-6)
    assert float(model.action_norm.std.min()) >= 1e-3


def test_learns_and_acts_through_train(dataset, tmp_path):
    cfg = tiny_config(dataset)
    cfg.train.steps, cfg.train.batch_size, cfg.train.val_every, cfg.train.checkpoint_every = 60, 16, 60, 60
    cfg.train.runs_dir, cfg.train.run_name, cfg.train.progress, cfg.train.threads = str(tmp_path), "bc", False, 1
    run_dir = train(cfg)
    with open(run_dir / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f)]
    losses = [float(r["loss"]) for r in rows if r["loss"]]
    assert losses[-1] < 0.8 * losses[0]  # (3 episodes: the held-out one is not expected to improve)

    policy = load_policy(run_dir)
    assert isinstance(policy.model, BCModel) and policy.config.policy == "bc"
    with pytest.raises(ValueError, match="compile: policy 'bc' has no compiled inference path"):
        load_policy(run_dir, compile=True)
    episode = EpisodeDataset(dataset).load_episode(0)
    policy.reset()
    action = policy.select_action(episode.observation(0))
    arm = next(iter(action.values()))
    assert arm["target_pos"].shape == (3,) and arm["target_quat_wxyz"].shape == (4,) and arm["gripper"].shape == (1,)
