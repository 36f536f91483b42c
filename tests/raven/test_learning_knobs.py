"""The knobs that buy training speed and sampling quality (issue 13), each a config field with a test:

- ``flow.samples_per_observation``: k (noise, time) draws per encoded observation;
- ``flow.sample_noise_scale``: the starting noise at inference (0 = deterministic from x0 = 0);
- ``model.n_obs_steps = 1``: a history of one step;
- inference overrides at load time (``eval.py --set``), refused for anything the weights depend on.
"""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok.groups import SE3
from geotok.testing import assert_equivariant, invariant

from raven.checkpoint import INFERENCE_OVERRIDES, load_model, save_model
from raven.flow import FlowMatching
from test_model_equivariance import _random_actions, g_elements, make_model, move_batch, random_obs, tiny_config


def _repeat(x, k: int):
    if isinstance(x, torch.Tensor):
        return x.repeat_interleave(k, 0)
    return {key: _repeat(v, k) for key, v in x.items()}


@pytest.mark.parametrize("num_arms, padded", [(1, False), (2, False), (2, True)])
def test_k_samples_per_observation_equal_the_batch_repeated_k_times(num_arms, padded):
    cfg = tiny_config(num_arms)
    cfg.flow.samples_per_observation = 3
    cfg.flow.mask_padded_actions = padded  # then each draw counts the steps of its own observation
    model = make_model(cfg, 1)
    batch = {"obs": random_obs(cfg, batch=2, seed=4), "action": _random_actions(cfg, 2, 5)}
    pad = torch.zeros(2, cfg.model.horizon, dtype=torch.bool)
    pad[1, -3:] = True
    batch["action_is_pad"] = pad
    got = model.compute_loss(batch, generator=torch.Generator().manual_seed(7))
    model.config.flow.samples_per_observation = 1
    want = model.compute_loss(_repeat(batch, 3), generator=torch.Generator().manual_seed(7))
    for key in want:
        torch.testing.assert_close(got[key], want[key], atol=1e-12, rtol=1e-12)


@settings(max_examples=5, deadline=None)
@given(g=g_elements, seed=st.integers(0, 2**16))
def test_loss_with_k_samples_and_one_observation_step_is_invariant(g, seed):
    cfg = tiny_config(2)
    cfg.flow.samples_per_observation = 2
    cfg.model.n_obs_steps = 1
    model = make_model(cfg, seed % 3)
    batch = {"obs": random_obs(cfg, batch=2, seed=seed), "action": _random_actions(cfg, 2, seed + 1)}

    def loss(b):
        return model.compute_loss(b, generator=torch.Generator().manual_seed(seed))["loss"]

    assert_equivariant(loss, (batch,), move_batch, invariant, g=g)


def test_samples_per_observation_must_be_positive():
    cfg = tiny_config(1)
    cfg.flow.samples_per_observation = 0
    with pytest.raises(ValueError, match="samples_per_observation"):
        make_model(cfg)


def test_zero_start_noise_makes_sampling_deterministic():
    cfg = tiny_config(1)
    cfg.flow.sample_noise_scale = 0.0
    model = make_model(cfg, 2)
    obs = random_obs(cfg, batch=2, seed=3)
    a = model.sample(obs, generator=torch.Generator().manual_seed(1))
    b = model.sample(obs, generator=torch.Generator().manual_seed(2))
    assert torch.equal(a, b)
    zero = torch.zeros(model.noise_shape(2), dtype=torch.float64)
    torch.testing.assert_close(a, model.sample(obs, noise=zero), atol=0, rtol=0)


def test_start_noise_scale_scales_the_draw():
    draws = {}
    for scale in (None, 0.5):
        flow = FlowMatching(num_steps=1, schedule="linear", sample_noise_scale=scale)
        # v = 0: the sample is the starting noise itself
        draws[scale] = flow.sample(lambda x, t: torch.zeros_like(x), (1000, 3), generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(draws[0.5], 0.5 * draws[None])
    with pytest.raises(ValueError, match="sample_noise_scale"):
        FlowMatching(sample_noise_scale=-1.0)


def test_inference_overrides_apply_and_training_fields_are_refused(tmp_path):
    cfg = tiny_config(1)
    model = make_model(cfg, 0).float()
    save_model(tmp_path, model.state_dict(), cfg)
    loaded, config = load_model(tmp_path, overrides=["flow.sample_noise_scale=0", "model.n_action_steps=2", "flow.num_steps=5"])
    assert config.flow.sample_noise_scale == 0.0 and config.model.n_action_steps == 2
    assert loaded.flow.sample_noise_scale == 0.0 and loaded.flow.num_steps == 5
    with pytest.raises(ValueError, match="model.feature_type"):
        load_model(tmp_path, overrides=["model.feature_type=4s+4v+4p"])
    assert "flow.sample_noise_scale" in INFERENCE_OVERRIDES


def test_cached_frames_give_the_same_samples(tmp_path):
    from raven.data import SequenceDataset
    from raven.synthetic import write_synthetic_dataset

    write_synthetic_dataset(tmp_path / "data", episodes=3, seed=0)
    plain = SequenceDataset(tmp_path / "data", obs_steps=2, crop=None, train=False)
    cached = SequenceDataset(tmp_path / "data", obs_steps=2, crop=None, train=False, cache_frames=True)
    for index in (0, 5, len(plain) - 1, 5):
        a, b = plain[index]["obs"]["cameras"], cached[index]["obs"]["cameras"]
        for cam in a:
            assert torch.equal(a[cam]["rgb"], b[cam]["rgb"])
    assert cached._frame_cache  # frames were kept
    _, val = cached.split(0.5, seed=0)
    assert val.cache_frames
