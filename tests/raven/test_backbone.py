"""The ResNet backbone: GroupNorm, no max-pool, 5 x 5 cells on 76 x 76, torchvision-format weights."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from geotok.rays import conv_geometry

from raven.backbone import (
    ResNetBackbone,
    build_backbone,
    convert_torchvision_state_dict,
    load_torchvision_weights,
    resnet18_groupnorm,
    small_resnet,
)


def torchvision_resnet18_state_dict(seed: int = 0) -> dict[str, torch.Tensor]:
    """A state dict with exactly torchvision's ``resnet18`` keys and shapes (BatchNorm, fc), written
    out here independently of raven.backbone."""
    g = torch.Generator().manual_seed(seed)
    sd: dict[str, torch.Tensor] = {}

    def bn(prefix: str, c: int) -> None:
        sd[f"{prefix}.weight"] = torch.rand(c, generator=g) + 0.5
        sd[f"{prefix}.bias"] = torch.randn(c, generator=g) * 0.1
        sd[f"{prefix}.running_mean"] = torch.randn(c, generator=g)
        sd[f"{prefix}.running_var"] = torch.rand(c, generator=g) + 0.5
        sd[f"{prefix}.num_batches_tracked"] = torch.tensor(1000)

    sd["conv1.weight"] = torch.randn(64, 3, 7, 7, generator=g) * 0.05
    bn("bn1", 64)
    cin = 64
    for stage, c in enumerate([64, 128, 256, 512], start=1):
        for block in range(2):
            p = f"layer{stage}.{block}"
            sd[f"{p}.conv1.weight"] = torch.randn(c, cin if block == 0 else c, 3, 3, generator=g) * 0.05
            bn(f"{p}.bn1", c)
            sd[f"{p}.conv2.weight"] = torch.randn(c, c, 3, 3, generator=g) * 0.05
            bn(f"{p}.bn2", c)
            if block == 0 and stage > 1:
                sd[f"{p}.downsample.0.weight"] = torch.randn(c, cin, 1, 1, generator=g) * 0.05
                bn(f"{p}.downsample.1", c)
        cin = c
    sd["fc.weight"] = torch.randn(1000, 512, generator=g) * 0.01
    sd["fc.bias"] = torch.zeros(1000)
    return sd


@pytest.mark.parametrize("size, cells", [(76, 5), (84, 6), (64, 4), (36, 3)])
def test_feature_map_size(size, cells):
    net = small_resnet()
    out = net(torch.rand(2, 3, size, size))
    assert out.shape == (2, net.out_channels, cells, cells)
    assert net.feature_geometry().output_size(size, size) == (cells, cells)


def test_resnet18_gives_5x5_on_76():
    net = resnet18_groupnorm()
    assert not any(isinstance(m, (nn.BatchNorm2d, nn.MaxPool2d)) for m in net.modules())
    norms = [m for m in net.modules() if isinstance(m, nn.GroupNorm)]
    assert norms and all(m.num_groups == m.num_channels // 16 for m in norms)
    with torch.no_grad():
        out = net(torch.randint(0, 256, (1, 3, 76, 76), dtype=torch.uint8))
    assert out.shape == (1, 512, 5, 5)


def test_feature_geometry_matches_the_convolutions():
    """Stride 16, offset 0, as geotok.rays.conv_geometry computes from the trunk's layers."""
    net = small_resnet()
    trunk = [net.conv1] + [getattr(net, f"layer{k}")[0].conv1 for k in (2, 3, 4)]
    stride, offset = conv_geometry(trunk)
    geo = net.feature_geometry()
    assert stride == (geo.stride, geo.stride) and offset == (geo.offset, geo.offset)


def test_torchvision_state_dict_loads():
    sd = torchvision_resnet18_state_dict()
    net = resnet18_groupnorm()
    load_torchvision_weights(net, sd)
    own = net.state_dict()
    converted = convert_torchvision_state_dict(sd)
    assert set(converted) == set(own)
    assert not any(k.startswith("fc.") or "running" in k or "num_batches" in k for k in converted)
    for k in own:
        torch.testing.assert_close(own[k], sd[k])  # BN affine -> GN affine, convs as they are


def test_weights_load_from_files(tmp_path):
    from safetensors.torch import save_file

    sd = torchvision_resnet18_state_dict(seed=1)
    pt, st = tmp_path / "resnet18.pth", tmp_path / "resnet18.safetensors"
    torch.save(sd, pt)
    save_file({k: v.contiguous() for k, v in sd.items()}, str(st))
    x = torch.rand(1, 3, 76, 76)
    outs = []
    for path in (pt, st):
        net = build_backbone(pretrained=str(path)).eval()
        torch.testing.assert_close(net.conv1.weight, sd["conv1.weight"])
        with torch.no_grad():
            outs.append(net(x))
    torch.testing.assert_close(outs[0], outs[1])
    random_init = build_backbone().eval()
    with torch.no_grad():
        assert (random_init(x) - outs[0]).abs().max() > 1e-3


def test_bad_weights_are_rejected(tmp_path):
    sd = torchvision_resnet18_state_dict()
    with pytest.raises(ValueError, match="shape mismatch"):
        load_torchvision_weights(small_resnet(), sd)
    del sd["layer1.0.conv1.weight"]
    with pytest.raises(ValueError, match="missing"):
        load_torchvision_weights(resnet18_groupnorm(), sd)
    with pytest.raises(ValueError, match="no weights file"):
        load_torchvision_weights(resnet18_groupnorm(), tmp_path / "nope.pth")
    with pytest.raises(ValueError, match="widths"):
        ResNetBackbone((16, 32, 64))
    with pytest.raises(ValueError, match="images"):
        small_resnet()(torch.rand(1, 1, 76, 76))


def test_torchvision_source_is_guarded():
    try:
        import torchvision  # noqa: F401
    except ImportError:
        with pytest.raises(ValueError, match="torchvision"):
            load_torchvision_weights(resnet18_groupnorm(), "torchvision")
    else:  # pragma: no cover - torchvision is not installed here
        pytest.skip("torchvision installed: loading would download weights")


@pytest.mark.parametrize("strides", [(1, 2, 2, 2), (2, 2, 2, 1), (2, 1, 2, 2)])
def test_stage_strides_keep_the_feature_geometry(strides):
    """Wherever the stage strides sit, the trunk's stride-2 convolutions give stride 16, offset 0."""
    from raven.backbone import ResNetBackbone

    net = ResNetBackbone((8, 8, 16, 16), (1, 1, 1, 1), strides=strides)
    trunk = [net.conv1] + [getattr(net, f"layer{k}")[0].conv1 for k in (1, 2, 3, 4)]
    stride, offset = conv_geometry(trunk)
    geo = net.feature_geometry()
    assert stride == (geo.stride, geo.stride) and offset == (geo.offset, geo.offset)
    assert net(torch.rand(2, 3, 76, 76)).shape == (2, 16, 5, 5)


@pytest.mark.parametrize("strides", [(1, 1, 2, 2), (2, 2, 2, 2), (3, 1, 1, 1), (1, 2, 2)])
def test_bad_stage_strides_are_refused(strides):
    from raven.backbone import ResNetBackbone

    with pytest.raises(ValueError, match="strides"):
        ResNetBackbone((8, 8, 16, 16), (1, 1, 1, 1), strides=strides)
