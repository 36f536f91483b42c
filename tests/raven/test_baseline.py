"""The Diffusion Policy baseline: it trains through the same loop, checkpoints, and drives RavenPolicy.

Nothing here claims the baseline is equivariant: it is not.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from raven.baseline.unet1d import ConditionalUnet1D
from raven.checkpoint import load_policy
from raven.config import preset
from raven.data import EpisodeDataset
from raven.synthetic import write_synthetic_dataset
from raven.training import train


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("diffpo_data")
    write_synthetic_dataset(root, episodes=3, seed=1)
    return root


def test_unet_shapes_and_conditioning():
    torch.manual_seed(0)
    net = ConditionalUnet1D(10, 12, diffusion_step_embed_dim=16, down_dims=(16, 32, 64))
    x = torch.randn(2, 16, 10)
    t = torch.tensor([3, 50])
    cond = torch.randn(2, 12)
    out = net(x, t, cond)
    assert out.shape == x.shape
    assert not torch.allclose(net(x, t, cond + 1.0), out)  # the conditioning is used
    assert not torch.allclose(net(x, torch.tensor([90, 1]), cond), out)  # so is the timestep
    with pytest.raises(ValueError, match="horizon"):
        net(torch.randn(2, 10, 10), t, cond)


def _cfg(dataset, tmp_path, steps):
    cfg = preset("cpu-small")
    cfg.policy = "diffpo"
    cfg.data.dataset = str(dataset)
    cfg.model.backbone_widths = (8, 8, 16, 16)
    cfg.diffpo.down_dims = (16, 32, 64)
    cfg.diffpo.diffusion_step_embed_dim = 16
    cfg.diffpo.num_inference_steps = 5
    cfg.train.steps = steps
    cfg.train.batch_size = 8
    cfg.train.warmup_steps = 5
    cfg.train.val_every = 1000
    cfg.train.checkpoint_every = steps
    cfg.train.runs_dir = str(tmp_path / "runs")
    cfg.train.run_name = "diffpo"
    cfg.train.progress = False
    cfg.train.threads = 1
    return cfg


def test_diffpo_trains_checkpoints_and_acts(dataset, tmp_path):
    cfg = _cfg(dataset, tmp_path, steps=40)
    run_dir = train(cfg)
    with open(run_dir / "metrics.csv") as f:
        losses = [float(row["loss"]) for row in csv.DictReader(f) if row["loss"]]
    assert losses[-1] < losses[0]  # epsilon-prediction loss falls from ~1

    policy = load_policy(run_dir)
    assert type(policy.model).__name__ == "DiffusionPolicyModel"
    episode = EpisodeDataset(dataset).load_episode(0)
    policy.reset()
    action = policy.select_action(episode.observation(0))
    assert set(action) == set(policy.config.model.robots)
    arm = next(iter(action.values()))
    assert arm["target_pos"].shape == (3,) and arm["target_quat_wxyz"].shape == (4,) and arm["gripper"].shape == (1,)
    assert np.linalg.norm(arm["target_quat_wxyz"]) == pytest.approx(1.0, abs=1e-6)
    assert policy.last_chunk is not None and next(iter(policy.last_chunk.values()))["target_pos"].shape == (16, 3)
