"""RAVEN-abs (appendix D): its absolute world-frame targets move with the world, tested like RAVEN's
(tests/raven/test_model_equivariance.py) with geotok.testing's helpers; its U-Net alone is rotation-equivariant;
it depends on the observation; it trains through train() and drives the closed loop."""

from __future__ import annotations

import csv

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import quat_wxyz_to_matrix
from geotok.testing import GroupAction, assert_equivariant, invariant, rotate_vectors, transform_points
from geotok.testing.strategies import rotations, se3_elements
from raven.checkpoint import load_policy
from raven.config import preset
from raven.data import EpisodeDataset
from raven.policies import build_model, get_policy
from raven.policies.raven_abs import EquivariantUnet1d, RavenAbsModel
from raven.synthetic import write_synthetic_dataset
from raven.training import train
from test_model_equivariance import move_world, random_obs, tiny_config

rotate_matrices = GroupAction(lambda g, R: g.rotation @ R, "rotate_matrices")


def abs_config(num_arms: int = 1):
    cfg = tiny_config(num_arms)
    cfg.policy = "raven-abs"
    cfg.raven_abs.unet_dims, cfg.raven_abs.n_groups = (8, 16), 4
    return cfg


def make_model(cfg, seed: int = 0, dtype=torch.float64) -> RavenAbsModel:
    torch.manual_seed(seed)
    model = build_model(cfg).to(dtype).eval()
    with torch.no_grad():  # non-trivial statistics
        model.position_scale.fill_(3.7)
        for mm in list(model.gripper_state) + list(model.gripper_action):
            mm.centre.uniform_(-0.1, 0.1)
            mm.scale.uniform_(2.0, 10.0)
    return model


def absolute(model, noise):
    def fn(obs, x0):
        out = model.predict_absolute(obs, noise=x0)
        return [(out[r]["target_pos"], quat_wxyz_to_matrix(out[r]["target_quat_wxyz"]), out[r]["gripper"]) for r in model.robots]
    return fn


def test_registered_and_shapes():
    spec = get_policy("raven-abs")
    assert spec.model_cls is RavenAbsModel and spec.section == "raven_abs"
    assert preset("cpu-small", policy="raven-abs").raven_abs.unet_dims == (32, 64)
    cfg = abs_config(2)
    model = make_model(cfg)
    obs = random_obs(cfg, batch=2, seed=0)
    out = model.predict_absolute(obs)
    assert set(out) == {"robot0", "robot1"}
    assert out["robot0"]["target_pos"].shape == (2, 6, 3) and out["robot0"]["target_quat_wxyz"].shape == (2, 6, 4)
    batch = {"obs": obs, "action": {r: {"target_pos": v["target_pos"], "target_quat_wxyz": v["target_quat_wxyz"],
                                         "gripper": v["gripper"]} for r, v in out.items()}}
    model.train()
    losses = model.compute_loss(batch)
    assert set(losses) == {"loss", "loss_translation", "loss_rotation", "loss_gripper"}
    losses["loss"].backward()
    assert all(p.grad is not None for p in model.unet.parameters())


def test_config_errors():
    cfg = abs_config()
    cfg.model.feature_type = "8s+4v"
    with pytest.raises(ValueError, match="point channels for the offset"):
        RavenAbsModel(cfg)
    cfg = abs_config()
    cfg.raven_abs.unet_dims = (8, 8, 8, 8)  # 8 does not divide the horizon 6
    with pytest.raises(ValueError, match="model.horizon 6 must be divisible by 8"):
        RavenAbsModel(cfg)
    with pytest.raises(ValueError, match="dims"):
        EquivariantUnet1d(1, 3, 4, 2, dims=())


g_elements = se3_elements(dtype=torch.float64, max_translation=100.0)


@settings(max_examples=8, deadline=None)
@given(g=g_elements, seed=st.integers(0, 2**16), num_arms=st.sampled_from([1, 2]))
def test_absolute_targets_are_equivariant(g, seed, num_arms):
    cfg = abs_config(num_arms)
    model = make_model(cfg, seed % 5)
    obs = random_obs(cfg, batch=2, seed=seed)
    noise = torch.randn(model.noise_shape(2), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    actions = [(transform_points, rotate_matrices, invariant)] * num_arms
    # the noise is in the end effectors' frames: the same numbers in every world frame
    assert_equivariant(absolute(model, noise), (obs, noise), (move_world, invariant), actions, g=g)


@settings(max_examples=4, deadline=None)
@given(g=se3_elements(dtype=torch.float64, max_translation=10.0), seed=st.integers(0, 2**16))
def test_absolute_targets_are_equivariant_in_float32(g, seed):
    cfg = abs_config(1)
    model = make_model(cfg, seed % 3, dtype=torch.float32)
    obs = random_obs(cfg, batch=1, seed=seed)
    noise = torch.randn(model.noise_shape(1), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    actions = [(transform_points, rotate_matrices, invariant)]
    # float32 network on float64 inputs: positions up to ~10 m, so a millimetre-level tolerance
    assert_equivariant(absolute(model, noise), (obs, noise), (move_world, invariant), actions, g=g, atol=2e-3, rtol=2e-3)


@settings(max_examples=6, deadline=None)
@given(g=g_elements, seed=st.integers(0, 2**16))
def test_seeded_samples_are_equivariant(g, seed):
    """Without fixed noise: the same generator seed gives the same sample moved by g (the noise is drawn in the
    end effector's frame), so a seeded rollout in a moved world frame repeats the nominal one."""
    cfg = abs_config(2)
    model = make_model(cfg, seed % 5)
    obs = random_obs(cfg, batch=2, seed=seed)

    def seeded(o):
        out = model.predict_absolute(o, generator=torch.Generator().manual_seed(seed))
        return [(out[r]["target_pos"], quat_wxyz_to_matrix(out[r]["target_quat_wxyz"]), out[r]["gripper"]) for r in model.robots]

    assert_equivariant(seeded, obs, move_world, [(transform_points, rotate_matrices, invariant)] * 2, g=g)
    with pytest.raises(ValueError, match=r"noise: expected shape \(2, 2, 6, 10\)"):
        model.predict_absolute(obs, noise=torch.zeros(2, 2, 6, 9, dtype=torch.float64))


@settings(max_examples=10, deadline=None)
@given(R=rotations(dtype=torch.float64), seed=st.integers(0, 2**16))
def test_unet_is_rotation_equivariant(R, seed):
    from geotok.groups import SE3

    g = SE3(R, torch.zeros(3, dtype=torch.float64))
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed % 11)
    net = EquivariantUnet1d(2, 6, 5, 3, dims=(8, 16), groups=4).double()
    s, v = torch.randn(2, 2, 8, generator=gen, dtype=torch.float64), torch.randn(2, 6, 3, 8, generator=gen, dtype=torch.float64)
    cs, cv = torch.randn(2, 5, generator=gen, dtype=torch.float64), torch.randn(2, 3, 3, generator=gen, dtype=torch.float64)
    rot_channels = GroupAction(lambda g, x: (g.rotation @ x.transpose(-1, -2).unsqueeze(-1)).squeeze(-1).transpose(-1, -2), "rotate_channels")
    assert_equivariant(lambda s, v, cs, cv: net(s, v, cs, cv), (s, v, cs, cv), (invariant, rot_channels, invariant, rotate_vectors),
                       (invariant, rot_channels), g=g)


def test_targets_depend_on_the_observation():
    cfg = abs_config(1)
    model = make_model(cfg)
    obs = random_obs(cfg, batch=1, seed=1)
    noise = torch.randn(model.noise_shape(1), dtype=torch.float64)
    base = model.predict_absolute(obs, noise=noise)["robot0"]["target_pos"]
    other = random_obs(cfg, batch=1, seed=2)
    other["robots"] = obs["robots"]
    for c in obs["cameras"]:
        other["cameras"][c] = dict(obs["cameras"][c], rgb=other["cameras"][c]["rgb"])
    assert (model.predict_absolute(other, noise=noise)["robot0"]["target_pos"] - base).abs().max() > 1e-6


def test_trains_and_acts(tmp_path):
    torch.set_num_threads(1)
    data = write_synthetic_dataset(tmp_path / "data", episodes=2, steps=16, size=40, seed=4)
    cfg = preset("cpu-small", policy="raven-abs")
    m = cfg.model
    m.backbone_widths, m.feature_type, m.num_heads, m.time_embedding_dim, m.crop_size = (8, 8, 16, 16), "8s+4v+4p", 2, 16, 36
    cfg.raven_abs.unet_dims, cfg.flow.num_steps = (8, 16), 2
    cfg.data.dataset = str(data)
    t = cfg.train
    t.steps, t.batch_size, t.warmup_steps, t.val_every, t.checkpoint_every = 40, 8, 5, 40, 40
    t.runs_dir, t.run_name, t.progress, t.threads = str(tmp_path / "runs"), "abs", False, 1
    run_dir = train(cfg)
    with open(run_dir / "metrics.csv") as f:
        losses = [float(r["loss"]) for r in csv.DictReader(f) if r["loss"]]
    assert losses[-1] < losses[0]
    policy = load_policy(run_dir)
    assert isinstance(policy.model, RavenAbsModel)
    episode = EpisodeDataset(data).load_episode(0)
    policy.reset()
    arm = next(iter(policy.select_action(episode.observation(0)).values()))
    assert arm["target_pos"].shape == (3,) and abs(float((arm["target_quat_wxyz"] ** 2).sum()) - 1) < 1e-6
