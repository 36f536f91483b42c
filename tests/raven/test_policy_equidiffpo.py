"""EquiDiffPo: registration, shapes, clear errors, the field layouts, its C8 equivariance, and that it learns.

Which group elements are exact (and so tested with tight tolerances):

- the action and proprioception layouts, the fusion layer and the denoiser: every element of C8 (no pixel grid);
- the image encoder and so the whole conditioning: the rot90 subgroup {0, 90, 180, 270 degrees}, which maps the
  pixel grid of a square image onto itself. The 45-degree elements are only approximate there (documented in
  docs/raven/policies/equidiffpo.rst), and no test claims otherwise.

escnn stores its sampled filter and linear bases in float32, so even a float64 model agrees with its rotated self
to about 1e-7 rather than 1e-15: the float64 tolerances below are 1e-6.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import SE3, matrix_to_quat_wxyz, quat_wxyz_to_matrix
from geotok.testing import assert_equivariant
from geotok.testing.strategies import rotations
from raven.checkpoint import load_policy
from raven.config import preset
from raven.data import EpisodeDataset, SequenceDataset
from raven.policies import build_model, get_policy
from raven.policies.equidiffpo import EquiDiffPoConfig, EquiDiffPoModel
from raven.policies.equidiffpo.encoder import EquivariantImageEncoder
from raven.policies.equidiffpo.layout import absolute_layout, cyclic_gspace, relative_layout
from raven.training import train

ORDER = 8


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/raven/conftest.py
DATASET_SEED = 3  # of the module's ``dataset`` fixture (tests/raven/conftest.py)


def tiny_config(dataset=None, action_space="absolute", num_arms=1):
    cfg = preset("cpu-small", policy="equidiffpo")
    e = cfg.equidiffpo
    e.enc_n_hidden, e.act_emb_dim, e.down_dims, e.diffusion_step_embed_dim = 8, 4, (16, 32, 64), 16
    e.num_inference_steps, e.action_space = 4, action_space
    cfg.model.backbone_widths = (8, 8, 16, 16)
    cfg.model.crop_size = 36
    if dataset is None:
        cfg.model.cameras, cfg.model.camera_models = ("agentview", "wrist"), ("pinhole", "pinhole")
        cfg.model.robots = tuple(f"robot{i}" for i in range(num_arms))
        cfg.model.gripper_dims = (2,) * num_arms
    else:
        cfg.data.dataset = str(dataset)
    return cfg


def random_obs(cfg, B=2, seed=0, dtype=torch.float32, side=None):
    g = torch.Generator().manual_seed(seed)
    To, s = cfg.model.n_obs_steps, side or cfg.model.crop_size
    q = torch.randn(B, To, 4, generator=g, dtype=torch.float64)
    return {
        "cameras": {c: {"rgb": torch.randint(0, 256, (B, To, 3, s, s), generator=g, dtype=torch.uint8)} for c in cfg.model.cameras},
        "robots": {r: {"eef_pos": (torch.randn(B, To, 3, generator=g, dtype=torch.float64) * 0.2).to(dtype),
                       "eef_quat_wxyz": (q / q.norm(dim=-1, keepdim=True)).to(dtype),
                       "gripper": torch.rand(B, To, 2, generator=g, dtype=torch.float64).to(dtype)} for r in cfg.model.robots},
    }


def random_batch(cfg, B=2, seed=0):
    g = torch.Generator().manual_seed(seed + 100)
    Ta = cfg.model.horizon
    tq = torch.randn(B, Ta, 4, generator=g)
    action = {r: {"target_pos": torch.randn(B, Ta, 3, generator=g) * 0.2, "target_quat_wxyz": tq / tq.norm(dim=-1, keepdim=True),
                  "gripper": torch.rand(B, Ta, 1, generator=g) * 2 - 1} for r in cfg.model.robots}
    return {"obs": random_obs(cfg, B, seed), "action": action, "action_is_pad": torch.zeros(B, Ta, dtype=torch.bool)}


def z_rotation(k: int, dtype=torch.float64) -> torch.Tensor:
    """The element k of C8: a rotation by 2 pi k / 8 about the world z axis."""
    a = 2 * math.pi * k / ORDER
    c, s = math.cos(a), math.sin(a)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=dtype)


def element_index(g: SE3) -> int:
    """The C8 element a z-rotation SE3 stands for."""
    R = g.rotation.to(torch.float64)
    k = round(math.atan2(float(R[1, 0]), float(R[0, 0])) / (2 * math.pi / ORDER)) % ORDER
    assert torch.allclose(R, z_rotation(k), atol=1e-9), "g: expected a rotation by a multiple of 45 degrees about z"
    return k


def c8_elements(ks):
    return [SE3(z_rotation(k), torch.zeros(3, dtype=torch.float64)) for k in ks]


def regular_action(model, fields_axis_last=True):
    """Acts on a tensor (..., F * N) of regular fields (escnn's layout) by the regular representation."""
    G = model.gspace.fibergroup

    def act(g, x):
        P = torch.as_tensor(model.gspace.regular_repr(G.element(element_index(g))), dtype=x.dtype)
        return (x.reshape(*x.shape[:-1], -1, ORDER) @ P.T).reshape(x.shape)

    return act


def obs_action(model):
    """A world rotation about the vertical axis through the model's rotation centre: the agent-view image rotates
    about its centre (rot90 per 90 degrees; only 90-degree multiples are defined on the grid), end-effector poses
    rotate, the wrist image and the gripper state do not change."""

    def act(g, obs):
        k = element_index(g)
        if k % 2:
            raise AssertionError("the pixel grid has no 45-degree rotation")
        R = z_rotation(k)
        c = model.centre.to(torch.float64)
        out = {"cameras": dict(obs["cameras"]), "robots": {}}
        out["cameras"][model.agentview] = {"rgb": torch.rot90(obs["cameras"][model.agentview]["rgb"], k // 2, (-2, -1))}
        for arm, rob in obs["robots"].items():
            p = rob["eef_pos"].to(torch.float64)
            Rq = quat_wxyz_to_matrix(rob["eef_quat_wxyz"].to(torch.float64))
            out["robots"][arm] = {"eef_pos": (p - c) @ R.T + c, "eef_quat_wxyz": matrix_to_quat_wxyz(R @ Rq), "gripper": rob["gripper"]}
        return out

    return act


# -- registration and presets ---------------------------------------------------------------------------------
def test_registered_with_presets():
    spec = get_policy("equidiffpo")
    assert spec.model_cls is EquiDiffPoModel and spec.section == "equidiffpo"
    small, paper = preset("cpu-small", policy="equidiffpo"), preset("paper", policy="equidiffpo")
    assert small.policy == paper.policy == "equidiffpo"
    assert small.equidiffpo.enc_n_hidden < paper.equidiffpo.enc_n_hidden == 128
    assert paper.equidiffpo.down_dims == (512, 1024, 2048) and paper.equidiffpo.order == 8
    assert (paper.equidiffpo.num_train_timesteps, paper.equidiffpo.num_inference_steps) == (100, 100)
    assert paper.equidiffpo.action_space == "absolute"


# -- layouts: the change of basis transforms by escnn's representation --------------------------------------
@settings(max_examples=15, deadline=None)
@given(R_eef=rotations(batch_shape=(3,)), R_target=rotations(batch_shape=(3,)), k=st.integers(0, ORDER - 1),
       seed=st.integers(0, 2**16))
def test_action_layouts_transform_like_their_field_types(R_eef, R_target, k, seed):
    gen = torch.Generator().manual_seed(seed)
    p_eef, p_target = torch.randn(3, 3, generator=gen, dtype=torch.float64), torch.randn(3, 3, generator=gen, dtype=torch.float64) * 100
    grip = torch.randn(3, 1, generator=gen, dtype=torch.float64)
    gs = cyclic_gspace(ORDER)
    g = z_rotation(k)

    def absolute(p, R):
        return torch.cat([p, R[..., :, 0], R[..., :, 1], grip], -1)

    def relative(pe, Re, pt, Rt):
        return torch.cat([pt - pe, (Rt @ Re.transpose(-1, -2)).flatten(-2), grip], -1)

    for layout, before, after in [
        (absolute_layout(), absolute(p_target, R_target), absolute(p_target @ g.T, g @ R_target)),
        (relative_layout(), relative(p_eef, R_eef, p_target, R_target), relative(p_eef @ g.T, g @ R_eef, p_target @ g.T, g @ R_target)),
    ]:
        rho = torch.as_tensor(layout.field_type(gs, 1).representation(gs.fibergroup.element(k)), dtype=torch.float64)
        fields = layout.to_fields(before)
        torch.testing.assert_close(layout.to_fields(after), fields @ rho.T, atol=1e-9, rtol=1e-9)
        torch.testing.assert_close(layout.from_fields(fields), before, atol=1e-12, rtol=1e-12)


# -- shapes and errors ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("action_space, num_arms", [("absolute", 1), ("relative", 1), ("absolute", 2)])
def test_shapes(action_space, num_arms):
    torch.manual_seed(0)
    cfg = tiny_config(action_space=action_space, num_arms=num_arms)
    model = build_model(cfg)
    batch = random_batch(cfg)
    losses = model.compute_loss(batch)
    assert set(losses) == {"loss", "loss_translation", "loss_rotation", "loss_gripper"}
    assert all(v.ndim == 0 and torch.isfinite(v) for v in losses.values())
    model.eval()
    out = model.predict_absolute(batch["obs"], generator=torch.Generator().manual_seed(0))
    assert set(out) == set(cfg.model.robots)
    for fields in out.values():
        assert fields["target_pos"].shape == (2, 16, 3) and fields["gripper"].shape == (2, 16, 1)
        torch.testing.assert_close(fields["target_quat_wxyz"].norm(dim=-1), torch.ones(2, 16))
    assert model.noise_shape(2) == (2, 16, num_arms * (10 if action_space == "absolute" else 13))


@pytest.mark.parametrize("action_space", ["absolute", "relative"])
def test_actions_round_trip(action_space):
    cfg = tiny_config(action_space=action_space)
    model = build_model(cfg)
    model.centre.copy_(torch.tensor([0.1, -0.2, 0.3]))
    model.position_scale.copy_(torch.tensor([2.0, 2.0, 5.0]))
    batch = random_batch(cfg)
    natural = model.natural_actions(batch["obs"], batch["action"])
    back = model.absolute_targets(batch["obs"], model.from_fields(model.to_fields(natural)))["robot0"]
    act = batch["action"]["robot0"]
    torch.testing.assert_close(back["target_pos"], act["target_pos"], atol=1e-5, rtol=1e-5)
    dot = (back["target_quat_wxyz"] * act["target_quat_wxyz"]).sum(-1).abs()
    torch.testing.assert_close(dot, torch.ones_like(dot), atol=1e-5, rtol=1e-5)


def test_errors():
    cfg = tiny_config()
    cfg.model.cameras = ()
    with pytest.raises(ValueError, match="model.cameras"):
        EquiDiffPoModel(cfg)
    cfg = tiny_config()
    cfg.equidiffpo.action_space = "delta"
    with pytest.raises(ValueError, match="equidiffpo.action_space: expected one of"):
        EquiDiffPoModel(cfg)
    cfg = tiny_config()
    cfg.equidiffpo.order = 6
    with pytest.raises(ValueError, match="equidiffpo.order"):
        EquiDiffPoModel(cfg)
    cfg = tiny_config()
    cfg.equidiffpo.agentview_camera = "frontview"
    with pytest.raises(ValueError, match="equidiffpo.agentview_camera: expected one of"):
        EquiDiffPoModel(cfg)
    cfg = tiny_config()
    model = EquiDiffPoModel(cfg)
    batch = random_batch(cfg)
    del batch["obs"]["cameras"]["wrist"]
    with pytest.raises(ValueError, match="cameras \\['wrist'\\] missing"):
        model.compute_loss(batch)
    batch = random_batch(cfg)
    batch["obs"]["cameras"]["agentview"]["rgb"] = batch["obs"]["cameras"]["agentview"]["rgb"][..., :30]
    with pytest.raises(ValueError, match="images: expected square RGB images"):
        model.compute_loss(batch)
    with pytest.raises(ValueError, match="noise: expected"):
        model.eval().predict_absolute(random_obs(cfg), noise=torch.zeros(3))


def test_state_dict_keys_do_not_depend_on_the_mode():
    # escnn caches expanded filters as buffers in eval mode; the model keeps its layers out of that, so EMA copies,
    # checkpoints and fresh models agree
    model = build_model(tiny_config())
    keys = set(model.state_dict())
    assert keys == set(model.eval().state_dict()) == set(model.train().state_dict())
    assert not any(k.endswith(".filter") or k.endswith(".expanded_bias") for k in keys)
    other = build_model(tiny_config()).eval()
    other.load_state_dict(model.state_dict())


# -- equivariance ------------------------------------------------------------------------------------------------
def test_image_encoder_is_exactly_equivariant_under_rot90_with_escnn():
    torch.manual_seed(1)
    enc = EquivariantImageEncoder(ORDER, n_hidden=8, blocks=1).double().eval()
    x = torch.rand(2, 3, 29, 29, dtype=torch.float64)  # odd side: the 3x3 stride-2 pools
    y = enc(x)
    G = enc.gspace.fibergroup
    from escnn import nn as enn

    for k in (1, 2, 3):
        # escnn's own action on the output fibres (a GeometricTensor of regular fields) is the oracle
        field = enn.GeometricTensor(y[:, :, None, None], enn.FieldType(enc.gspace, 8 * [enc.gspace.regular_repr]))
        want = field.transform(G.element(2 * k)).tensor[:, :, 0, 0]
        torch.testing.assert_close(enc(torch.rot90(x, k, (-2, -1))), want, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("action_space", ["absolute", "relative"])
def test_conditioning_is_equivariant_under_rot90(action_space):
    torch.manual_seed(2)
    cfg = tiny_config(action_space=action_space)
    model = build_model(cfg).double().eval()
    model.centre.copy_(torch.tensor([0.2, -0.1, 0.4]))
    model.position_scale.copy_(torch.tensor([3.0, 3.0, 7.0]))
    obs = random_obs(cfg, dtype=torch.float64)
    assert_equivariant(model.condition, (obs,), obs_action(model), regular_action(model), g=c8_elements([0, 2, 4, 6]),
                       atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("action_space", ["absolute", "relative"])
def test_denoiser_is_equivariant_under_all_of_c8(action_space):
    torch.manual_seed(3)
    cfg = tiny_config(action_space=action_space, num_arms=2)
    model = build_model(cfg).double().eval()
    B = 2
    x = torch.randn(B, 16, model.action_size, dtype=torch.float64)
    t = torch.tensor([3, 71])
    cond = torch.randn(B, model.denoiser.cond_fields * ORDER, dtype=torch.float64)
    G = model.gspace.fibergroup

    def act_fields(g, y):
        rho = torch.as_tensor(model.action_type.representation(G.element(element_index(g))), dtype=y.dtype)
        return y @ rho.T

    assert_equivariant(model.denoiser, (x, t, cond), (act_fields, None, regular_action(model)), act_fields,
                       g=c8_elements(range(ORDER)), atol=1e-6, rtol=1e-6)


def test_equivariance_float32():
    torch.manual_seed(4)
    cfg = tiny_config()
    model = build_model(cfg).eval()
    obs = random_obs(cfg)
    assert_equivariant(model.condition, (obs,), obs_action(model), regular_action(model), g=c8_elements([2, 4]),
                       atol=1e-4, rtol=1e-4)


# -- statistics and learning -------------------------------------------------------------------------------------
@pytest.mark.parametrize("action_space", ["absolute", "relative"])
def test_statistics_commute_with_rotations(dataset, action_space):
    cfg = tiny_config(dataset, action_space=action_space)
    data = SequenceDataset(dataset, obs_steps=2, action_steps=16, crop=36)
    cfg.model.cameras, cfg.model.robots = tuple(data.camera_names), tuple(data.robot_names)
    cfg.model.gripper_dims = tuple(data.gripper_dims[r] for r in data.robot_names)
    model = build_model(cfg)
    get_policy("equidiffpo").fit(model, data, max_samples=0, seed=0)
    assert model.position_scale[0] == model.position_scale[1]  # one xy scale: the normalization commutes with C8
    assert model.offset_scale[0] == model.offset_scale[1]
    low = data.low_dim_arrays()
    p = np.concatenate([low["robots"]["robot0"]["eef_pos"]] + ([low["actions"]["robot0"]["target_pos"]] if action_space == "absolute" else []))
    normalized = model.normalize_position(torch.as_tensor(p, dtype=torch.float32))
    assert float(normalized.abs().max()) <= 1.0 + 1e-5
    assert float(normalized[:, :2].abs().max()) == pytest.approx(1.0, abs=1e-5)


def test_learns_and_acts_through_train(dataset, tmp_path):
    cfg = tiny_config(dataset)
    cfg.train.steps, cfg.train.batch_size, cfg.train.val_every, cfg.train.checkpoint_every = 40, 8, 40, 40
    cfg.train.warmup_steps = 5
    cfg.train.runs_dir, cfg.train.run_name, cfg.train.progress, cfg.train.threads = str(tmp_path), "equidiffpo", False, 1
    run_dir = train(cfg)
    with open(run_dir / "metrics.csv") as f:
        losses = [float(r["loss"]) for r in csv.DictReader(f) if r["loss"]]
    assert losses[-1] < 0.9 * losses[0]  # epsilon-prediction loss (seeded run: 1.21 -> 1.00 in 40 steps)

    policy = load_policy(run_dir)
    assert isinstance(policy.model, EquiDiffPoModel) and policy.config.policy == "equidiffpo"
    episode = EpisodeDataset(dataset).load_episode(0)
    policy.reset()
    action = policy.select_action(episode.observation(0))
    arm = next(iter(action.values()))
    assert arm["target_pos"].shape == (3,) and arm["target_quat_wxyz"].shape == (4,) and arm["gripper"].shape == (1,)
    assert np.linalg.norm(arm["target_quat_wxyz"]) == pytest.approx(1.0, abs=1e-6)
