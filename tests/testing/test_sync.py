"""geotok.testing.sync: the calls that would synchronise host and device are counted, others are not."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from geotok import GeometricTokens, RayTokenizer
from geotok.cameras import PinholeCamera
from geotok.groups import SE3
from geotok.testing import HostSyncCount, assert_no_host_sync, count_host_syncs
from geotok.testing.strategies import se3_elements


def test_each_synchronising_call_is_counted():
    x = torch.arange(4.0)
    with count_host_syncs() as syncs:
        bool(x.all())
        float(x[1])
        int(x[2])
        x[0].item()
        x.tolist()
        torch.nonzero(x)
        x[x > 1]  # a boolean mask: the output size depends on the values
        torch.repeat_interleave(x, torch.tensor([1, 2, 0, 1]))
    assert syncs.calls == {"__bool__": 1, "__float__": 1, "__int__": 1, "item": 1, "tolist": 1, "nonzero": 1,
                           "__getitem__": 1, "repeat_interleave": 1}
    assert syncs.total == 8
    assert all("test_sync.py" in site for site in syncs.sites), syncs.sites


def test_device_side_work_is_not_counted():
    x = torch.randn(5, 3)
    with count_host_syncs() as syncs:
        y = torch.where(x > 0, x, -x).sum(0)
        x[torch.tensor([0, 2])]  # integer index: the output size is static
        x[:, 1:].norm(dim=-1).clamp_min(1e-3)
        torch.repeat_interleave(x, 2, dim=0)
        _ = y.shape, x.ndim
    assert syncs.total == 0, syncs.summary()


def test_assert_no_host_sync_names_the_site():
    assert assert_no_host_sync(lambda a: a * 2, torch.ones(2)).tolist() == [2.0, 2.0]

    def reads_a_value(a):
        return a * float(a.sum())

    with pytest.raises(AssertionError, match=r"(?s)reads_a_value: expected no host-device synchronisation, got 1 .*__float__ at .*test_sync\.py"):
        assert_no_host_sync(reads_a_value, torch.ones(2))


def test_summary_lists_counts_and_sites():
    record = HostSyncCount()
    assert record.total == 0 and record.summary().startswith("0 host-device")
    with count_host_syncs() as record:
        for _ in range(3):
            bool(torch.ones(()))
    assert record.total == 3
    assert "3 __bool__" in record.summary() and "3 x __bool__ at" in record.summary()


@settings(max_examples=10, deadline=None)
@given(pose=se3_elements(dtype=torch.float64, max_translation=100.0), size=st.integers(1, 3))
def test_ray_tokenizer_trusted_path_reads_no_value(pose: SE3, size: int):
    """The public layers' trusted path (validate=False) runs without a host-device synchronisation,
    and gives the tokens of the checked path."""
    torch.manual_seed(0)
    tok = RayTokenizer(4, "2s+1v+1p").double()
    cam = PinholeCamera(torch.tensor([[20.0, 0, 11.5], [0, 21.0, 12.0], [0, 0, 1]], dtype=torch.float64), width=24, height=24)
    fmap = torch.randn(2, 4, size, size + 1, dtype=torch.float64)
    with count_host_syncs() as syncs:
        checked = tok(fmap, cam, pose)
    assert syncs.total > 0  # the checked path reads values (finite extrinsics, mirrored camera, the mask)
    with count_host_syncs() as syncs:
        trusted = tok(fmap, cam, pose, validate=False)
    assert syncs.total == 0, syncs.summary()
    assert isinstance(trusted, GeometricTokens) and trusted.mask is None and checked.mask is None
    torch.testing.assert_close(trusted.features, checked.features, rtol=0, atol=0)
    torch.testing.assert_close(trusted.poses.as_matrix(), checked.poses.as_matrix(), rtol=0, atol=0)
