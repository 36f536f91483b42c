"""End-to-end SE(3) equivariance of the RAVEN network (section 4.3 of the paper).

Moving the whole world by ``g`` (every camera extrinsic ``M -> g M`` and every end-effector pose
``P -> g P``; images, intrinsics and gripper states unchanged) must

- leave the encoder's token features unchanged and move its token poses by ``g``;
- leave the sampled relative actions unchanged (same flow noise);
- move the absolute targets by ``g`` (positions ``R_g p + t_g``, orientations ``R_g R``);

for one or two arms and a mix of pinhole and fisheye cameras, in float64 to ~1e-9.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import SE3, quat_wxyz_to_matrix
from geotok.testing import GroupAction, assert_equivariant, invariant, transform_points, transform_tokens
from geotok.testing.strategies import se3_elements

from raven.blending import BLENDINGS
from raven.config import preset
from raven.model import RavenModel
from raven.policy import RavenPolicy
from raven.sim.world_frame import transform_action, transform_observation

IMAGE = 36  # small images: 3 x 3 feature cells per camera


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/raven/conftest.py


def tiny_config(num_arms: int = 1, cameras=("front", "wrist"), models=("pinhole", "fisheye")):
    cfg = preset("cpu-small")
    m = cfg.model
    m.backbone_widths, m.backbone_blocks = (8, 8, 16, 16), (1, 1, 1, 1)
    m.feature_type, m.num_heads = "8s+4v+4p", 2
    m.encoder_blocks, m.decoder_blocks = 1, 2
    m.time_embedding_dim, m.ffn_multiplier = 16, 2
    m.horizon, m.n_action_steps, m.crop_size = 6, 3, IMAGE
    m.n_obs_steps = 2  # the paper's history (cpu-small has one step): the history path is tested too
    m.cameras, m.camera_models = tuple(cameras), tuple(models)
    m.robots = tuple(f"robot{i}" for i in range(num_arms))
    m.gripper_dims = tuple(2 for _ in range(num_arms))
    cfg.flow.num_steps = 3
    return cfg


def make_model(cfg, seed: int = 0) -> RavenModel:
    torch.manual_seed(seed)
    model = RavenModel(cfg).double().eval()
    with torch.no_grad():  # non-trivial normalization statistics
        for mm in list(model.normalizer.translation) + list(model.normalizer.gripper_state):
            mm.centre.uniform_(-0.1, 0.1)
            mm.scale.uniform_(2.0, 10.0)
    return model


def random_obs(cfg, batch: int, seed: int) -> dict:
    """A random observation-history batch (float64) with plausible cameras."""
    gen = torch.Generator().manual_seed(seed)
    To = cfg.model.n_obs_steps
    cams = {}
    for name, model in zip(cfg.model.cameras, cfg.model.camera_models):
        f = 30.0 + 10 * torch.rand(batch, To, generator=gen, dtype=torch.float64)
        K = torch.zeros(batch, To, 3, 3, dtype=torch.float64)
        K[..., 0, 0], K[..., 1, 1] = f, f * 1.05
        K[..., 0, 2], K[..., 1, 2] = (IMAGE - 1) / 2 + 1.5, (IMAGE - 1) / 2 - 2.0
        K[..., 2, 2] = 1.0
        dist = torch.zeros(batch, To, 4, dtype=torch.float64)
        if model == "fisheye":
            dist[..., 0] = 0.02
            dist[..., 1] = -0.005
        M = SE3.random((batch, To), generator=gen, dtype=torch.float64).as_matrix()
        cams[name] = {
            "rgb": torch.randint(0, 256, (batch, To, 3, IMAGE, IMAGE), generator=gen, dtype=torch.uint8),
            "intrinsics": K,
            "extrinsics": M,
            "distortion": dist,
        }
    robots = {}
    for r, G in zip(cfg.model.robots, cfg.model.gripper_dims):
        pose = SE3.random((batch, To), generator=gen, dtype=torch.float64)
        pos, quat = pose.to_pos_quat_wxyz()
        robots[r] = {"eef_pos": pos, "eef_quat_wxyz": quat, "gripper": 0.04 * torch.rand(batch, To, G, generator=gen, dtype=torch.float64)}
    return {"cameras": cams, "robots": robots}


# the global action on an observation (extrinsics and end-effector poses left-multiplied by g): the one
# the world-frame evaluation applies, here on batches of tensors
move_world = GroupAction(lambda g, obs: transform_observation(obs, g), "move_world")
rotate_matrices = GroupAction(lambda g, R: g.rotation @ R, "rotate_matrices")

# a global g (batch shape ()), drawn near identity, near pi, with large translations, ...
g_elements = se3_elements(dtype=torch.float64, max_translation=100.0)


@settings(max_examples=10)
@given(g=g_elements, seed=st.integers(0, 2**16), num_arms=st.sampled_from([1, 2, 3]))
def test_encoder_tokens_are_equivariant(g, seed, num_arms):
    cfg = tiny_config(num_arms)
    model = make_model(cfg, seed % 7)
    obs = random_obs(cfg, batch=2, seed=seed)
    tokens = model.encode(obs)
    assert tokens.num_tokens == cfg.model.n_obs_steps * (2 * 9 + num_arms)
    assert_equivariant(model.encode, (obs,), move_world, transform_tokens, g=g)


@settings(max_examples=10)
@given(g=g_elements, seed=st.integers(0, 2**16), num_arms=st.sampled_from([1, 2, 3]))
def test_relative_actions_invariant_and_absolute_targets_equivariant(g, seed, num_arms):
    cfg = tiny_config(num_arms)
    model = make_model(cfg, seed % 5)
    obs = random_obs(cfg, batch=2, seed=seed)
    noise = torch.randn(model.noise_shape(2), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)

    # relative actions: invariant with the same noise
    rel = model.sample(obs, noise=noise)
    assert rel.shape == (2, num_arms, cfg.model.horizon, 10) and torch.isfinite(rel).all()
    assert_equivariant(lambda o: model.sample(o, noise=noise), (obs,), move_world, invariant, g=g)

    # absolute targets: positions transform as points, orientations are left-multiplied by R_g
    def absolute(o):
        out = model.predict_absolute(o, noise=noise)
        return [(out[r]["target_pos"], quat_wxyz_to_matrix(out[r]["target_quat_wxyz"]), out[r]["gripper"]) for r in model.robots]

    actions = [(transform_points, rotate_matrices, invariant)] * num_arms
    assert_equivariant(absolute, (obs,), move_world, actions, g=g)


def test_relative_actions_depend_on_the_observation():
    """Guard against a trivially invariant network: other images or poses give other actions."""
    cfg = tiny_config(1)
    model = make_model(cfg)
    obs = random_obs(cfg, batch=1, seed=1)
    noise = torch.randn(model.noise_shape(1), dtype=torch.float64)
    base = model.sample(obs, noise=noise)
    other_images = random_obs(cfg, batch=1, seed=2)
    other_images["robots"] = obs["robots"]
    for c in obs["cameras"]:
        other_images["cameras"][c] = dict(obs["cameras"][c], rgb=other_images["cameras"][c]["rgb"])
    assert (model.sample(other_images, noise=noise) - base).abs().max() > 1e-6
    # moving only the cameras (not the robot) is not a global motion: the actions change
    g = SE3.random((), generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    moved = transform_observation(obs, g)
    moved["robots"] = obs["robots"]
    assert (model.sample(moved, noise=noise) - base).abs().max() > 1e-6


def numpy_steps(o: dict, camera_models) -> list[dict]:
    """The steps of a batch-of-one history (``random_obs``) as numpy observations of the policy API."""
    out = []
    for s in range(next(iter(o["robots"].values()))["eef_pos"].shape[1]):
        cams = {c: {"rgb": v["rgb"][0, s].permute(1, 2, 0).numpy(), "intrinsics": v["intrinsics"][0, s].numpy(),
                    "extrinsics": v["extrinsics"][0, s].numpy(), "model": m, "distortion": v["distortion"][0, s].numpy()}
                for (c, v), m in zip(o["cameras"].items(), camera_models)}
        robots = {r: {k: x[0, s].numpy() for k, x in v.items()} for r, v in o["robots"].items()}
        out.append({"cameras": cams, "robots": robots})
    return out


@settings(max_examples=5)
@given(g=se3_elements(dtype=torch.float64, max_translation=10.0), seed=st.integers(0, 2**16))
def test_policy_absolute_targets_move_with_the_world(g, seed):
    """Through the numpy policy API (crop, history, relative -> absolute), float32 geometry tolerance."""
    cfg = tiny_config(2)
    cfg.model.crop_size = IMAGE - 4
    model = make_model(cfg, seed % 3)
    obs_t = random_obs(cfg, batch=1, seed=seed)

    noise = torch.randn(model.noise_shape(1), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)

    def run(o):
        policy = RavenPolicy(model, cfg)
        policy.reset()
        first, second = numpy_steps(o, cfg.model.camera_models)
        policy.predict_action_chunk(first, noise=noise)
        return policy.predict_action_chunk(second, noise=noise)

    a = run(obs_t)
    b = run(transform_observation(obs_t, g))
    R, t = g.rotation.numpy(), g.translation.numpy()
    for r in cfg.model.robots:
        assert a[r]["target_pos"].shape == (cfg.model.horizon, 3)
        np.testing.assert_allclose(b[r]["target_pos"], a[r]["target_pos"] @ R.T + t, atol=1e-7 * (1 + np.abs(t).max()))
        Ra = quat_wxyz_to_matrix(torch.as_tensor(a[r]["target_quat_wxyz"])).numpy()
        Rb = quat_wxyz_to_matrix(torch.as_tensor(b[r]["target_quat_wxyz"])).numpy()
        np.testing.assert_allclose(Rb, R @ Ra, atol=1e-7)
        np.testing.assert_allclose(b[r]["gripper"], a[r]["gripper"], atol=1e-9)


@settings(max_examples=6)
@given(g=se3_elements(dtype=torch.float64, max_translation=10.0), seed=st.integers(0, 2**16),
       blending=st.sampled_from(BLENDINGS), n_action_steps=st.integers(1, 3))
def test_closed_loop_actions_move_with_the_world(g, seed, blending, n_action_steps):
    """select_action over an episode, re-planning every ``n_action_steps`` and blending the overlapping chunks
    (``model.chunk_blending``): every executed target moves with the world (the same seeded flow noise)."""
    cfg = tiny_config(1)
    cfg.model.crop_size = IMAGE - 4
    cfg.model.n_action_steps, cfg.model.chunk_blending, cfg.model.ensemble_decay = n_action_steps, blending, 0.3
    model = make_model(cfg, seed % 3)
    episode_cfg = preset("cpu-small")
    episode_cfg.model = dataclasses.replace(cfg.model, n_obs_steps=7)  # random_obs draws 7 steps of one episode
    episode = random_obs(episode_cfg, batch=1, seed=seed)

    def run(o):
        policy = RavenPolicy(model, cfg, generator=torch.Generator().manual_seed(seed))
        policy.reset()
        return [policy.select_action(step) for step in numpy_steps(o, cfg.model.camera_models)]

    a = run(episode)
    b = run(transform_observation(episode, g))
    R, t = g.rotation.numpy(), g.translation.numpy()
    for step_a, step_b in zip(a, b):
        pa, pb = step_a["robot0"], step_b["robot0"]
        np.testing.assert_allclose(pb["target_pos"], R @ pa["target_pos"] + t, atol=1e-7 * (1 + np.abs(t).max()))
        Ra = quat_wxyz_to_matrix(torch.as_tensor(pa["target_quat_wxyz"])).numpy()
        Rb = quat_wxyz_to_matrix(torch.as_tensor(pb["target_quat_wxyz"])).numpy()
        np.testing.assert_allclose(Rb, R @ Ra, atol=1e-7)
        np.testing.assert_allclose(pb["gripper"], pa["gripper"], atol=1e-9)


@settings(max_examples=10)
@given(g=se3_elements(dtype=torch.float64, max_translation=10.0), seed=st.integers(0, 2**16))
def test_float32_model_is_equivariant_to_float32_tolerance(g, seed):
    """The float32 network (what trains): relative actions and encoder tokens to ~1e-4 relative."""
    cfg = tiny_config(2)
    model = make_model(cfg, seed % 5).float()
    obs = random_obs(cfg, batch=2, seed=seed)
    noise = torch.randn(model.noise_shape(2), generator=torch.Generator().manual_seed(seed))
    assert_equivariant(model.encode, (obs,), move_world, transform_tokens, g=g, atol=1e-4, rtol=1e-4)
    assert_equivariant(lambda o: model.sample(o, noise=noise), (obs,), move_world, invariant, g=g, atol=1e-4, rtol=1e-4)


def test_cached_scene_keys_give_the_same_actions_and_go_stale_with_the_weights():
    """Sampling reuses each block's cross-attention keys/values of the scene over the flow steps
    (RelativeActionDecoder.prepare); that must not change the result, and a cache made before a
    weight update must be refused rather than silently used."""
    cfg = tiny_config(2)
    model = make_model(cfg, 1)
    obs = random_obs(cfg, batch=2, seed=11)
    noise = torch.randn(model.noise_shape(2), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    cached = model.sample(obs, noise=noise)
    plain = model.sample(obs, noise=noise, cache_memory=False)
    torch.testing.assert_close(cached, plain, atol=1e-12, rtol=0)

    scene = model.encode(obs)
    pose = model.current_eef_pose(obs)
    context = model.decoder.prepare(pose, scene)
    assert context.memory is not None and len(context.memory.layers) == cfg.model.decoder_blocks
    t = torch.full((2,), 0.3, dtype=torch.float64)
    torch.testing.assert_close(model.decoder.velocity(noise, t, context), model.decoder(noise, t, pose, scene),
                               atol=1e-12, rtol=0)
    with torch.no_grad():
        model.decoder.transformer.layers[0].cross_attn.v_proj.weight.mul_(1.5)
    with pytest.raises(ValueError, match="stale"):
        model.decoder.velocity(noise, t, context)
    with pytest.raises(ValueError, match="eef_pose"):
        model.decoder.prepare(pose[:, :1], scene)
    with pytest.raises(ValueError, match="x_t"):
        model.decoder.velocity(noise[:, :, :-1], t, model.decoder.prepare(pose, scene, cache_memory=False))
    with pytest.raises(ValueError, match="t: expected"):
        model.decoder(noise, t[:1], pose, scene)


def _random_actions(cfg, batch: int, seed: int) -> dict:
    gen = torch.Generator().manual_seed(seed)
    out = {}
    for r in cfg.model.robots:
        pose = SE3.random((batch, cfg.model.horizon), generator=gen, dtype=torch.float64)
        pos, quat = pose.to_pos_quat_wxyz()
        grip = torch.where(torch.rand(batch, cfg.model.horizon, 1, generator=gen) > 0.5, 1.0, -1.0).double()
        out[r] = {"target_pos": pos, "target_quat_wxyz": quat, "gripper": grip}
    return out


def _move_batch(g: SE3, batch: dict) -> dict:
    """The global action on a training batch: the observation and the absolute action targets."""
    return dict(batch, obs=transform_observation(batch["obs"], g), action=transform_action(batch["action"], g))


move_batch = GroupAction(_move_batch, "move_batch")


@settings(max_examples=10)
@given(g=g_elements, seed=st.integers(0, 2**16), num_arms=st.sampled_from([1, 2]))
def test_training_loss_is_invariant(g, seed, num_arms):
    """The whole training path (absolute targets -> relative actions -> normalization -> encoder ->
    decoder -> weighted loss) sees nothing of the world frame: same flow noise and times, same loss."""
    cfg = tiny_config(num_arms)
    model = make_model(cfg, seed % 5)
    batch = {"obs": random_obs(cfg, batch=2, seed=seed), "action": _random_actions(cfg, 2, seed + 1)}

    def losses(b):
        out = model.compute_loss(b, generator=torch.Generator().manual_seed(seed))
        return torch.stack([out["loss"], out["loss_translation"], out["loss_rotation"], out["loss_gripper"]])

    assert bool(torch.isfinite(losses(batch)).all())
    assert_equivariant(losses, (batch,), move_batch, invariant, g=g)
