"""ACT: registration, shapes, clear errors, the CVAE's KL term, temporal ensembling, and that it learns.

Nothing here claims ACT is equivariant: it is not.
"""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from raven.checkpoint import load_policy
from raven.config import preset
from raven.data import EpisodeDataset
from raven.policies import build_model, get_policy
from raven.policies.act import ACTModel, ACTPolicy
from raven.policies.act.model import sine_positions_2d
from raven.training import train


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/raven/conftest.py
DATASET_SEED = 4  # of the module's ``dataset`` fixture (tests/raven/conftest.py)


def tiny_config(dataset=None, num_arms=1):
    cfg = preset("cpu-small", policy="act")
    a = cfg.act
    a.hidden_dim, a.nheads, a.enc_layers, a.dec_layers, a.dim_feedforward, a.latent_dim = 16, 2, 1, 1, 32, 4
    cfg.model.backbone_widths = (8, 8, 16, 16)
    cfg.model.crop_size = 36
    if dataset is None:
        cfg.model.cameras, cfg.model.camera_models = ("agentview", "wrist"), ("pinhole", "pinhole")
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
    obs = {"cameras": {c: {"rgb": torch.randint(0, 256, (B, To, 3, s, s), generator=g, dtype=torch.uint8)} for c in cfg.model.cameras},
           "robots": {r: {"eef_pos": torch.randn(B, To, 3, generator=g), "eef_quat_wxyz": q / q.norm(dim=-1, keepdim=True),
                          "gripper": torch.rand(B, To, 2, generator=g)} for r in cfg.model.robots}}
    action = {r: {"target_pos": torch.randn(B, Ta, 3, generator=g), "target_quat_wxyz": tq / tq.norm(dim=-1, keepdim=True),
                  "gripper": torch.rand(B, Ta, 1, generator=g) * 2 - 1} for r in cfg.model.robots}
    return {"obs": obs, "action": action, "action_is_pad": torch.zeros(B, Ta, dtype=torch.bool)}


def test_registered_with_presets():
    spec = get_policy("act")
    assert spec.model_cls is ACTModel and spec.section == "act" and spec.closed_loop() is ACTPolicy
    small, paper = preset("cpu-small", policy="act"), preset("paper", policy="act")
    assert small.model.n_obs_steps == paper.model.n_obs_steps == 1  # ACT reads the current step only
    p = paper.act
    assert (p.hidden_dim, p.nheads, p.enc_layers, p.dec_layers, p.dim_feedforward, p.latent_dim) == (512, 8, 4, 7, 3200, 32)
    assert (p.kl_weight, p.dropout, p.temporal_agg, p.temporal_agg_k) == (10.0, 0.1, True, 0.01)
    assert (paper.train.lr, paper.train.weight_decay, paper.train.ema) == (1e-5, 1e-4, False)
    assert small.act.hidden_dim < p.hidden_dim


@pytest.mark.parametrize("num_arms", [1, 2])
def test_shapes(num_arms):
    torch.manual_seed(0)
    cfg = tiny_config(num_arms=num_arms)
    model = build_model(cfg)
    batch = random_batch(cfg)
    losses = model.compute_loss(batch)
    assert {"loss", "loss_translation", "loss_rotation", "loss_gripper", "loss_kl", "loss_l1"} <= set(losses)
    assert all(v.ndim == 0 and torch.isfinite(v) for v in losses.values())
    torch.testing.assert_close(losses["loss"], losses["loss_l1"] + cfg.act.kl_weight * losses["loss_kl"])
    model.eval()
    out = model.predict_absolute(batch["obs"])
    assert set(out) == set(cfg.model.robots)
    for fields in out.values():
        assert fields["target_pos"].shape == (3, 16, 3) and fields["gripper"].shape == (3, 16, 1)
        torch.testing.assert_close(fields["target_quat_wxyz"].norm(dim=-1), torch.ones(3, 16))
    # deterministic at evaluation (z = 0, dropout off); the frames are used
    torch.testing.assert_close(model.predict_absolute(batch["obs"])["robot0"]["target_pos"], out["robot0"]["target_pos"])
    other = random_batch(cfg, seed=1)
    other["obs"]["robots"] = batch["obs"]["robots"]
    assert not torch.allclose(model.predict_absolute(other["obs"])["robot0"]["target_pos"], out["robot0"]["target_pos"])


def test_padded_steps_do_not_count():
    torch.manual_seed(1)
    cfg = tiny_config()
    cfg.act.dropout = 0.0
    model = build_model(cfg)
    # fix the posterior (z = 0 exactly), so that only the L1 term can see the targets
    model.encode_latent = lambda proprio, actions: (torch.zeros(len(proprio), 4), torch.full((len(proprio), 4), -80.0))
    batch = random_batch(cfg)
    batch["action_is_pad"][:, 8:] = True
    base = model.compute_loss(batch)["loss_l1"]
    for r in cfg.model.robots:
        batch["action"][r]["target_pos"][:, 8:] += 10.0  # only the padded targets change
    torch.testing.assert_close(model.compute_loss(batch)["loss_l1"], base)
    batch["action"]["robot0"]["target_pos"][:, 0] += 10.0  # a real one
    assert float(model.compute_loss(batch)["loss_l1"]) > float(base) + 0.1


def test_kl_term_is_that_of_the_posterior_from_the_prior():
    cfg = tiny_config()
    cfg.act.dropout = 0.0
    model = build_model(cfg)
    batch = random_batch(cfg)
    losses = model.compute_loss(batch, generator=torch.Generator().manual_seed(0))
    mu, logvar = model.encode_latent(model.proprio(batch["obs"]["robots"]), model.absolute_actions(batch["action"]))
    posterior = torch.distributions.Normal(mu, (0.5 * logvar).exp())
    prior = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
    want = torch.distributions.kl_divergence(posterior, prior).sum(-1).mean()
    torch.testing.assert_close(losses["loss_kl"], want)
    assert float(want) > 0.0  # an untrained encoder's posterior is not the prior


def test_errors():
    cfg = tiny_config()
    cfg.model.cameras = ()
    with pytest.raises(ValueError, match="model.cameras"):
        ACTModel(cfg)
    cfg = tiny_config()
    cfg.act.hidden_dim, cfg.act.nheads = 20, 3
    with pytest.raises(ValueError, match="act.hidden_dim: expected a multiple of act.nheads"):
        ACTModel(cfg)
    cfg = tiny_config()
    cfg.act.dropout = 1.5
    with pytest.raises(ValueError, match="act.dropout"):
        ACTModel(cfg)
    model = ACTModel(tiny_config())
    batch = random_batch(tiny_config())
    del batch["obs"]["cameras"]["wrist"]
    with pytest.raises(ValueError, match="cameras \\['wrist'\\] missing"):
        model.compute_loss(batch)
    batch = random_batch(tiny_config())
    batch["obs"]["cameras"]["agentview"]["rgb"] = batch["obs"]["cameras"]["agentview"]["rgb"][:, 0]
    with pytest.raises(ValueError, match="expected \\(B, To, 3, h, w\\)"):
        model.compute_loss(batch)
    batch = random_batch(tiny_config())
    for r in batch["action"]:
        batch["action"][r] = {k: v[:, :10] for k, v in batch["action"][r].items()}
    with pytest.raises(ValueError, match="model.horizon"):
        model.compute_loss(batch)


def test_sine_positions_2d_distinguish_cells():
    pos = sine_positions_2d(3, 4, 16)
    assert pos.shape == (12, 16)
    assert torch.cdist(pos, pos).add(torch.eye(12) * 10).min() > 1e-3


def test_learns_and_acts_through_train(dataset, tmp_path):
    cfg = tiny_config(dataset)
    cfg.train.steps, cfg.train.batch_size, cfg.train.val_every, cfg.train.checkpoint_every = 60, 16, 60, 60
    cfg.train.lr = 1e-3
    cfg.train.runs_dir, cfg.train.run_name, cfg.train.progress, cfg.train.threads = str(tmp_path), "act", False, 1
    run_dir = train(cfg)
    with open(run_dir / "metrics.csv") as f:
        losses = [float(r["loss"]) for r in csv.DictReader(f) if r["loss"]]
    assert losses[-1] < 0.8 * losses[0]

    policy = load_policy(run_dir)
    assert isinstance(policy, ACTPolicy) and isinstance(policy.model, ACTModel) and policy.config.policy == "act"
    episode = EpisodeDataset(dataset).load_episode(0)
    policy.reset()
    assert policy.needs_frames()
    first = policy.select_action(episode.observation(0))
    second = policy.select_action(episode.observation(1))  # a chunk per step, ensembled with the previous one
    # ACT's temporal ensembling is RavenPolicy's "ensemble" blending with a prediction per step and ACT's k
    assert (policy.blending, policy.n_action_steps, policy._blender.ensemble_decay) == ("ensemble", 1, cfg.act.temporal_agg_k)
    assert len(policy._blender.chunks) == 2 and policy.needs_frames()
    for action in (first, second):
        arm = next(iter(action.values()))
        assert arm["target_pos"].shape == (3,) and arm["target_quat_wxyz"].shape == (4,) and arm["gripper"].shape == (1,)
        assert np.linalg.norm(arm["target_quat_wxyz"]) == pytest.approx(1.0, abs=1e-6)  # float32 network
    # without temporal ensembling (an inference setting: eval.py --set act.temporal_agg=false), the usual queue
    policy = load_policy(run_dir, overrides=["act.temporal_agg=false"])
    assert not policy.temporal_agg and (policy.blending, policy.n_action_steps) == ("none", cfg.model.n_action_steps)
    with pytest.raises(ValueError, match=r"overrides: \['act.kl_weight'\] change what the weights were trained for"):
        load_policy(run_dir, overrides=["act.kl_weight=1"])  # a training field of ACT's own section
    policy.reset()
    policy.select_action(episode.observation(0))
    assert not policy.needs_frames()  # the next prediction is n_action_steps away
