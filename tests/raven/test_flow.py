"""Flow matching: the time convention (noise at t = 0, data at t = 1), the step schedule, and
recovery of a known 2D Gaussian mixture by a trained velocity MLP."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from raven.flow import FlowMatching, action_loss_weights, time_schedule, weighted_action_loss


pytestmark = pytest.mark.usefixtures("one_thread")  # tests/raven/conftest.py


# -- convention ---------------------------------------------------------------------------------
def test_path_endpoints_and_target():
    x0 = torch.randn(4, 3, 2, dtype=torch.float64)
    x1 = torch.randn(4, 3, 2, dtype=torch.float64)
    fm = FlowMatching()
    torch.testing.assert_close(fm.interpolate(x0, x1, torch.zeros(4, dtype=torch.float64)), x0)  # noise at t = 0
    torch.testing.assert_close(fm.interpolate(x0, x1, torch.ones(4, dtype=torch.float64)), x1)  # data at t = 1
    t = torch.tensor([0.25, 0.5, 0.75, 0.1], dtype=torch.float64)
    xt = fm.interpolate(x0, x1, t)
    torch.testing.assert_close(xt, (1 - t)[:, None, None] * x0 + t[:, None, None] * x1)
    # the target is the time derivative of the path
    eps = 1e-6
    deriv = (fm.interpolate(x0, x1, t + eps) - fm.interpolate(x0, x1, t - eps)) / (2 * eps)
    torch.testing.assert_close(deriv, fm.target_velocity(x0, x1), atol=1e-8, rtol=1e-8)


@settings(max_examples=50)
@given(steps=st.integers(1, 40), scale=st.floats(0.0, 8.0), schedule=st.sampled_from(["exp", "linear"]))
def test_schedule_partitions_unit_interval(steps, scale, schedule):
    t0, dt = time_schedule(steps, schedule, scale, dtype=torch.float64)
    assert t0.shape == dt.shape == (steps,)
    assert float(t0[0]) == 0.0
    assert math.isclose(float(dt.sum()), 1.0, abs_tol=1e-12)
    torch.testing.assert_close(t0[1:], torch.cumsum(dt, 0)[:-1])
    assert bool((dt > 0).all()) and float(t0[-1]) < 1.0
    if schedule == "exp" and scale > 1e-3 and steps > 1:
        assert bool((dt[1:] < dt[:-1]).all())  # big steps near the noise, small near the data
    if schedule == "linear":
        torch.testing.assert_close(dt, torch.full_like(dt, 1.0 / steps))


def test_paper_schedule_values():
    t0, dt = time_schedule(10, "exp", 4.0, dtype=torch.float64)
    w = torch.exp(-4.0 * torch.arange(10, dtype=torch.float64) / 10)
    torch.testing.assert_close(dt, w / w.sum())
    assert 0.33 < float(dt[0]) < 0.34


@settings(max_examples=30)
@given(seed=st.integers(0, 2**16), steps=st.integers(1, 12), schedule=st.sampled_from(["exp", "linear"]))
def test_sampler_integrates_from_noise_to_data(seed, steps, schedule):
    """With the exact velocity of a point mass at c, v(x, t) = (c - x) / (1 - t), Euler on any
    schedule of this sampler lands exactly on c at t = 1 (it would diverge with the opposite convention)."""
    g = torch.Generator().manual_seed(seed)
    c = torch.randn(3, 5, generator=g, dtype=torch.float64)
    noise = torch.randn(3, 5, generator=g, dtype=torch.float64)
    fm = FlowMatching(num_steps=steps, schedule=schedule)
    seen = []

    def v(x, t):
        seen.append(float(t[0]))
        assert bool((t < 1).all())
        return (c - x) / (1 - t)[:, None]

    out, traj = fm.sample(v, noise=noise, return_trajectory=True)
    torch.testing.assert_close(out, c, atol=1e-10, rtol=1e-10)
    torch.testing.assert_close(traj[0], noise)
    assert len(traj) == steps + 1 and seen[0] == 0.0 and seen == sorted(seen)


def test_fixed_noise_is_used_as_is_and_sampling_is_deterministic():
    fm = FlowMatching(num_steps=4, noise_scale=3.0)
    noise = torch.randn(2, 6)
    torch.testing.assert_close(fm.sample(lambda x, t: torch.zeros_like(x), noise=noise), noise)
    a = fm.sample(lambda x, t: -x * t[:, None], noise=noise)
    b = fm.sample(lambda x, t: -x * t[:, None], noise=noise.clone())
    torch.testing.assert_close(a, b)
    drawn = fm.sample(lambda x, t: torch.zeros_like(x), (20000, 1), generator=torch.Generator().manual_seed(0))
    assert abs(float(drawn.std()) - 3.0) < 0.1  # noise scale


def test_training_pair_statistics():
    fm = FlowMatching()
    x1 = torch.full((20000, 2), 5.0, dtype=torch.float64)
    xt, t, target = fm.training_pair(x1, generator=torch.Generator().manual_seed(0))
    assert float(t.min()) >= 0 and float(t.max()) <= 1
    assert abs(float(t.mean()) - 0.5) < 0.01 and abs(float(t.var()) - 1 / 12) < 0.005  # uniform
    x0 = x1 - target
    torch.testing.assert_close(xt, (1 - t)[:, None] * x0 + t[:, None] * x1)
    assert abs(float(x0.mean())) < 0.03 and abs(float(x0.std()) - 1.0) < 0.03


def test_bad_arguments():
    with pytest.raises(ValueError, match="num_steps"):
        FlowMatching(num_steps=0)
    with pytest.raises(ValueError, match="schedule"):
        time_schedule(10, "cosine-ish")
    with pytest.raises(ValueError, match="noise_scale"):
        FlowMatching(noise_scale=0.0)
    with pytest.raises(ValueError, match="shape"):
        FlowMatching().sample(lambda x, t: x)
    with pytest.raises(ValueError, match="noise"):
        FlowMatching().sample(lambda x, t: x, (2, 3), noise=torch.zeros(2, 4))
    with pytest.raises(TypeError, match="noise"):
        FlowMatching().sample(lambda x, t: x, noise=[[0.0]])


# -- recovery of a known distribution -------------------------------------------------------------
MODES = torch.tensor([[-2.0, 0.0], [2.0, 0.0], [0.0, 2.5]])
WEIGHTS = torch.tensor([0.5, 0.3, 0.2])
SIGMA = 0.15


def sample_mixture(n: int, g: torch.Generator) -> torch.Tensor:
    k = torch.multinomial(WEIGHTS, n, replacement=True, generator=g)
    return MODES[k] + SIGMA * torch.randn(n, 2, generator=g)


class VelocityMLP(nn.Module):
    def __init__(self, hidden: int = 128) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(2 + 16, hidden), nn.SiLU(), nn.Linear(hidden, hidden), nn.SiLU(),
                                 nn.Linear(hidden, hidden), nn.SiLU(), nn.Linear(hidden, 2))
        self.register_buffer("freqs", torch.exp(torch.linspace(0, math.log(100.0), 8)))

    def forward(self, x, t):
        a = t[:, None] * self.freqs
        return self.net(torch.cat([x, torch.sin(a), torch.cos(a)], -1))


@pytest.fixture(scope="module")
def trained_velocity(one_thread):
    """A velocity MLP trained by flow matching on the mixture (2500 Adam steps, ~10 s)."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    fm = FlowMatching()
    net = VelocityMLP()
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 2500)
    for _ in range(2500):
        xt, t, target = fm.training_pair(sample_mixture(512, g), generator=g)
        loss = ((net(xt, t) - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    return net.eval()


@pytest.mark.parametrize(
    "sampler, min_close, weight_tol",
    [
        # the paper's sampler: 10 exponential steps (scale 4); its large first step costs some accuracy
        (FlowMatching(10, "exp", 4.0), 0.85, 0.08),
        # a fine uniform grid recovers the mixture closely: the velocity field itself is right
        (FlowMatching(100, "linear"), 0.95, 0.03),
    ],
    ids=["paper-10-exp", "100-linear"],
)
def test_sampler_recovers_a_gaussian_mixture(trained_velocity, sampler, min_close, weight_tol):
    """Stated tolerances: at least ``min_close`` of the samples within 4 sigma of a mode, mode
    weights within ``weight_tol``, mode means within 0.15 (the noise prior puts < 10% near a mode)."""
    with torch.no_grad():
        out = sampler.sample(trained_velocity, (4000, 2), generator=torch.Generator().manual_seed(1))
    d = torch.cdist(out, MODES)  # (n, 3)
    nearest = d.argmin(1)
    close = d.min(1).values < 4 * SIGMA
    assert float(close.float().mean()) > min_close
    weights = torch.bincount(nearest[close], minlength=3).float() / close.sum()
    torch.testing.assert_close(weights, WEIGHTS, atol=weight_tol, rtol=0)
    for k in range(3):
        mean = out[close & (nearest == k)].mean(0)
        assert float((mean - MODES[k]).norm()) < 0.15
    prior = torch.randn(4000, 2, generator=torch.Generator().manual_seed(2))
    assert float((torch.cdist(prior, MODES).min(1).values < 4 * SIGMA).float().mean()) < 0.1


# -- the weighted loss on the action layout -------------------------------------------------------
@settings(max_examples=25, deadline=None)
@given(B=st.integers(1, 3), A=st.integers(1, 2), Ta=st.integers(1, 5), seed=st.integers(0, 2**16),
       w=st.tuples(*[st.floats(0.0, 20.0)] * 3), masked=st.booleans())
def test_weighted_action_loss_is_the_mean_over_the_steps_that_count(B, A, Ta, seed, w, masked):
    gen = torch.Generator().manual_seed(seed)
    err = torch.rand(B, A, Ta, 10, generator=gen, dtype=torch.float64)
    keep = torch.rand(B, Ta, generator=gen) > 0.4 if masked else None
    weights = action_loss_weights(*w)
    assert torch.equal(weights, torch.tensor([w[0]] * 3 + [w[1]] * 6 + [w[2]]))  # float32, like the buffer
    out = weighted_action_loss(err, weights, keep)
    # the oracle: the kept (batch, arm, step) rows, then each part's numbers
    rows = err.permute(0, 2, 1, 3)[keep if keep is not None else torch.ones(B, Ta, dtype=torch.bool)]  # (n, A, 10)
    rows = rows.reshape(-1, 10)
    parts = {"loss_translation": slice(0, 3), "loss_rotation": slice(3, 9), "loss_gripper": slice(9, 10)}
    for name, sl in parts.items():
        expected = rows[:, sl].mean() if len(rows) else torch.zeros((), dtype=torch.float64)
        torch.testing.assert_close(out[name], expected)
    wt = weights.double()
    total = wt[0] * out["loss_translation"] + wt[3] * out["loss_rotation"] + wt[9] * out["loss_gripper"]
    torch.testing.assert_close(out["loss"], total)
    if keep is not None:  # what a padded step holds does not count
        junk = err + 100.0 * (~keep)[:, None, :, None]
        torch.testing.assert_close(weighted_action_loss(junk, weights, keep)["loss"], out["loss"])
        torch.testing.assert_close(weighted_action_loss(err, weights, torch.ones_like(keep))["loss"],
                                   weighted_action_loss(err, weights)["loss"])


def test_weighted_action_loss_errors_name_the_argument():
    err, w = torch.rand(2, 1, 4, 10), action_loss_weights(10.0, 10.0, 1.0)
    with pytest.raises(ValueError, match=r"err: expected \(B, A, Ta, 10\), got \(2, 4, 10\)"):
        weighted_action_loss(err[:, 0], w)
    with pytest.raises(ValueError, match=r"weights: expected \(10,\), got \(9,\)"):
        weighted_action_loss(err, w[:9])
    with pytest.raises(ValueError, match=r"keep: expected a bool tensor \(2, 4\)"):
        weighted_action_loss(err, w, torch.ones(2, 3, dtype=torch.bool))
    with pytest.raises(ValueError, match="keep: expected a bool tensor"):
        weighted_action_loss(err, w, torch.ones(2, 4))
