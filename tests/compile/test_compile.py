"""torch.compile: the layers, stacks and RAVEN's inference trace into one graph, don't recompile for a
new number of tokens when the token axis is marked dynamic, and give the eager outputs.

Graph breaks are counted with ``torch._dynamo.explain`` and recompilations with the ``eager``
backend (no code generation: fast); one tiny inductor compile checks the real backend.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import pytest
import torch
import torch._dynamo as dynamo
from torch._dynamo.utils import counters

from geotok import FeatureType, GeometricTokens
from geotok.groups import SE3
from geotok.nn import AttentionConfig, BlockConfig, FeedForwardConfig
from geotok.nn import GeometricTransformerDecoder, GeometricTransformerEncoder, GlobalPool, GTAttention

FT = FeatureType.parse("4s+2v+2p+2x2e")
BLOCK = BlockConfig(AttentionConfig(2), FeedForwardConfig(8))


def tokens(n: int, seed: int, *, mask: bool = True, dynamic: bool = False) -> GeometricTokens:
    gen = torch.Generator().manual_seed(seed)
    m = torch.rand(2, n, generator=gen) < 0.8 if mask else None
    t = GeometricTokens(torch.randn(2, n, FT.dim, generator=gen), SE3.random((2, n), generator=gen), FT, m)
    return t.mark_dynamic() if dynamic else t


def _modules():
    torch.manual_seed(0)
    return {
        "self-attention": (GTAttention(FT, num_heads=2), lambda m, q, k: m(q).features),
        "causal": (GTAttention(FT, num_heads=2), lambda m, q, k: m(q, causal=True).features),
        "cross-attention": (GTAttention(FT, num_heads=2, point_similarity="dot"), lambda m, q, k: m(q, k).features),
        "encoder": (GeometricTransformerEncoder(FT, 2, BLOCK), lambda m, q, k: m(q).features),
        "decoder": (GeometricTransformerDecoder(FT, 2, config=BLOCK), lambda m, q, k: m(q, k).features),
        "pool": (GlobalPool(FT), lambda m, q, k: m(q)),
    }


@pytest.fixture(autouse=True)
def _fresh_dynamo():
    # pytest captures logs at every level; dynamo's structured trace log would then format every
    # traced frame (minutes instead of seconds)
    trace_log = logging.getLogger("torch.__trace")
    level = trace_log.level
    trace_log.setLevel(logging.WARNING)
    dynamo.reset()
    counters.clear()
    yield
    dynamo.reset()
    trace_log.setLevel(level)


@pytest.mark.parametrize("name", list(_modules()))
def test_no_graph_breaks(name):
    module, call = _modules()[name]
    module.eval()
    q, k = tokens(5, 0), tokens(3, 1)
    explanation = dynamo.explain(lambda a, b: call(module, a, b))(q, k)
    assert explanation.graph_break_count == 0, [r.reason for r in explanation.break_reasons]
    assert explanation.graph_count == 1


@pytest.mark.parametrize("name", ["self-attention", "decoder"])
def test_no_recompile_for_new_token_counts(name):
    """One graph for 3 token counts (the token axis marked dynamic); outputs equal eager."""
    module, call = _modules()[name]
    module.eval()
    compiled = torch.compile(lambda a, b: call(module, a, b), backend="eager", fullgraph=True)
    for i, n in enumerate((3, 5, 8)):
        q, k = tokens(n, i, dynamic=True), tokens(n + 2, 10 + i, dynamic=True)
        torch.testing.assert_close(compiled(q, k), call(module, q, k), atol=1e-6, rtol=1e-6)
    assert counters["stats"]["unique_graphs"] == 1


def test_validation_still_runs_eagerly():
    """The value checks skipped inside a trace still reject bad input outside it."""
    R = torch.eye(3).expand(2, 3, 3).clone()
    R[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="rotation"):
        SE3(R, torch.zeros(2, 3))


def test_inductor_matches_eager():
    """The one real code-generating compile of the suite (tiny shapes)."""
    module = GeometricTransformerEncoder(FeatureType.parse("4s+2v+2p"), 1, BLOCK).eval()
    ft = module.feature_type
    gen = torch.Generator().manual_seed(0)
    t = GeometricTokens(torch.randn(1, 4, ft.dim, generator=gen), SE3.random((1, 4), generator=gen), ft)
    compiled = torch.compile(lambda x: module(x).features, backend="inductor", fullgraph=True)
    with torch.no_grad():
        torch.testing.assert_close(compiled(t), module(t).features, atol=1e-5, rtol=1e-5)


def _raven_test_models():
    """RAVEN's tiny test models (``tests/raven/test_model_equivariance.py``): ``make_model, random_obs, tiny_config``."""
    root = Path(__file__).resolve().parents[2]
    for p in (root / "examples" / "raven", root / "tests" / "raven"):
        if str(p) not in sys.path:
            sys.path.insert(0, str(p))
    pytest.importorskip("raven")
    from test_model_equivariance import make_model, random_obs, tiny_config

    return make_model, random_obs, tiny_config


def test_raven_sample_has_no_graph_breaks():
    """RavenModel.sample on a tiny synthetic config: one graph, the eager result."""
    make_model, random_obs, tiny_config = _raven_test_models()
    cfg = tiny_config(1)
    model = make_model(cfg)
    obs = random_obs(cfg, 2, 0)
    noise = torch.randn(model.noise_shape(2), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    run = lambda o: model.sample(o, noise=noise)  # noqa: E731
    explanation = dynamo.explain(run)(obs)
    assert explanation.graph_break_count == 0, [r.reason for r in explanation.break_reasons]
    dynamo.reset()
    compiled = torch.compile(run, backend="eager", fullgraph=True)
    torch.testing.assert_close(compiled(obs), run(obs), atol=1e-10, rtol=1e-10)


def test_raven_compiled_inference_equals_eager():
    """``RavenModel.compile_inference``: the sampler traced through AOT autograd (``aot_eager``: the graph inductor
    would get, without code generation), under ``no_grad`` (``inference_mode`` made AOT fail on input views);
    the start noise is drawn eagerly, so a seeded generator gives the eager samples."""
    make_model, random_obs, tiny_config = _raven_test_models()
    cfg = tiny_config(2)
    model = make_model(cfg).float()
    obs = random_obs(cfg, 2, 0)
    obs = {part: {n: {f: (v.float() if v.is_floating_point() else v) for f, v in d.items()} for n, d in group.items()}
           for part, group in obs.items()}
    eager = model.predict_absolute(obs, generator=torch.Generator().manual_seed(3))
    assert not model.inference_compiled
    model.compile_inference(backend="aot_eager", fullgraph=True)
    assert model.inference_compiled
    compiled = model.predict_absolute(obs, generator=torch.Generator().manual_seed(3))
    for arm in eager:
        for key in eager[arm]:
            torch.testing.assert_close(compiled[arm][key], eager[arm][key], atol=1e-5, rtol=1e-5)
    noise = torch.randn(model.noise_shape(2), generator=torch.Generator().manual_seed(4))
    torch.testing.assert_close(model.sample(obs, noise=noise), model.sample(obs, noise=noise, cache_memory=False),
                               atol=1e-5, rtol=1e-5)  # cache_memory=False runs eagerly
