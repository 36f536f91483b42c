"""The RAVEN inference path exported to ONNX: equal to eager within 1e-4 on recorded observations, run behind the
RavenPolicy interface, and refused clearly where it cannot be exported. A tiny cpu-small-like model keeps it short."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings

from geotok.testing import strategies as gst

pytest.importorskip("onnxruntime")
pytest.importorskip("onnxscript")

from raven.config import preset  # noqa: E402
from raven.data import SequenceDataset  # noqa: E402
from raven.export import ExportError, OnnxRavenModel, export_onnx, load_onnx_policy  # noqa: E402
from raven.model import RavenModel, fit_normalizer  # noqa: E402
from raven.synthetic import write_synthetic_dataset  # noqa: E402
from raven.training import describe_dataset  # noqa: E402
from tiny_models import TINY_CROP, shrink_raven  # noqa: E402


def _history(sample: dict) -> dict:
    """One dataset sample's observation as RavenPolicy.history_batch gives it (batch of one, float64 geometry)."""
    obs = sample["obs"]
    return {
        "cameras": {c: {k: (v if k == "rgb" else v.double())[None] for k, v in d.items()} for c, d in obs["cameras"].items()},
        "robots": {r: {k: v.double()[None] for k, v in d.items()} for r, d in obs["robots"].items()},
    }


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    cfg = preset("cpu-small")
    data = SequenceDataset(write_synthetic_dataset(root / "reach", episodes=1, steps=12, seed=0), crop=TINY_CROP, train=False,
                           obs_steps=cfg.model.n_obs_steps)
    describe_dataset(cfg, data)
    shrink_raven(cfg)
    torch.manual_seed(0)
    model = RavenModel(cfg)
    fit_normalizer(model, data)
    histories = [_history(data[i]) for i in (0, 7)]
    path = root / "tiny.onnx"
    report = export_onnx(model.eval(), path, histories)
    return model, histories, path, report


def test_the_exported_graph_equals_eager_on_recorded_observations(tiny):
    model, histories, path, report = tiny
    assert path.is_file() and report["max_abs_diff"] <= 1e-4 and report["observations"] == 2
    onnx_model = OnnxRavenModel(path)
    assert onnx_model.config.to_dict() == model.config.to_dict()  # the config travels in the file
    noise = torch.randn(model.noise_shape(1), generator=torch.Generator().manual_seed(3))
    for h in histories:
        eager = model.predict_absolute(h, noise=noise)
        got = onnx_model.predict_absolute(h, noise=noise)
        for arm, fields in eager.items():
            for f, v in fields.items():
                np.testing.assert_allclose(got[arm][f].numpy(), v.numpy(), atol=1e-4, err_msg=f"{arm}.{f}")


def test_the_onnx_policy_runs_behind_the_policy_interface(tiny):
    model, histories, path, _ = tiny
    policy = load_onnx_policy(path, n_action_steps=4)
    h = histories[0]
    obs = {  # one numpy observation step of the data contract (full-size frames: the policy crops them)
        "cameras": {c: {"rgb": d["rgb"][0, -1].permute(1, 2, 0).numpy(), "intrinsics": d["intrinsics"][0, -1].numpy(),
                        "extrinsics": d["extrinsics"][0, -1].numpy(), "model": "pinhole", "distortion": None}
                    for c, d in h["cameras"].items()},
        "robots": {r: {k: v[0, -1].numpy() for k, v in d.items()} for r, d in h["robots"].items()},
    }
    policy.reset()
    actions = [policy.select_action(obs) for _ in range(5)]  # a new chunk after 4
    a = actions[0]["robot0"]
    assert a["target_pos"].shape == (3,) and a["target_quat_wxyz"].shape == (4,) and a["gripper"].shape == (1,)
    assert np.isfinite(a["target_pos"]).all() and abs(np.linalg.norm(a["target_quat_wxyz"]) - 1) < 1e-6
    policy.observe(obs)  # the asynchronous interface
    chunk = policy.predict_chunk(policy.history_batch())
    assert chunk["robot0"]["target_pos"].shape == (model.config.model.horizon, 3)


def test_what_cannot_be_exported_is_refused_by_name(tiny, tmp_path):
    model, histories, _, _ = tiny
    with pytest.raises(ExportError, match="only RavenModel's inference path"):
        export_onnx(torch.nn.Linear(2, 2), tmp_path / "x.onnx", histories)
    with pytest.raises(ExportError, match="histories: expected at least one"):
        export_onnx(model, tmp_path / "x.onnx", [])
    two = {g: {n: {k: torch.cat([v, v]) for k, v in d.items()} for n, d in histories[0][g].items()}
           for g in ("cameras", "robots")}
    with pytest.raises(ExportError, match=r"expected a tensor \(1, To, \.\.\.\)"):
        export_onnx(model, tmp_path / "x.onnx", [two])
    with pytest.raises(FileNotFoundError, match="no ONNX file"):
        OnnxRavenModel(tmp_path / "missing.onnx")


def test_a_graph_that_differs_from_eager_is_not_written(tiny, tmp_path):
    model, histories, _, _ = tiny
    with pytest.raises(ExportError, match="differs from eager PyTorch by .* nothing was written"):
        export_onnx(model, tmp_path / "x.onnx", histories[:1], atol=-1.0)  # no difference passes a negative atol
    assert not (tmp_path / "x.onnx").exists() and not list(Path(tmp_path).glob(".x.onnx.*"))


@settings(max_examples=30)
@given(R=gst.rotations(batch_shape=(4,)), seed=gst.seeds())
def test_the_exportable_projection_equals_the_svd_one_near_rotations(R, seed):
    from geotok.groups import project_to_so3
    from raven.export import polar_rotation_newton

    noise = 1e-3 * torch.randn(R.shape, generator=torch.Generator().manual_seed(seed), dtype=R.dtype)
    for M in (R, R + noise):
        torch.testing.assert_close(polar_rotation_newton(M), project_to_so3(M), atol=1e-12, rtol=0)
