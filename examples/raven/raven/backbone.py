"""Image backbone: a ResNet with GroupNorm and without the initial max-pool.

RAVEN (appendix C) follows Diffusion Policy: ResNet-18 with every BatchNorm replaced by
``GroupNorm(C // 16, C)`` and, in addition, no max-pool after the stem, so a 76 x 76 crop gives a
5 x 5 feature map (stride 16). The module and parameter names are torchvision's (``conv1``,
``bn1``, ``layer1.0.conv1``, ``layer2.0.downsample.1``, ...), so a torchvision ResNet-18 state
dict loads directly: BatchNorm affine parameters become the GroupNorm affine parameters, running
statistics and the classifier ``fc`` are dropped.

Feature-map geometry: every convolution here has ``padding = (kernel - 1) // 2``, so output cell
``i`` of a stride-2 layer is centred on input index ``2 i``. The whole network therefore maps cell
``(i, j)`` to the pixel centre ``(u, v) = (16 j, 16 i)`` (pixel centres at integer coordinates):
stride 16, offset 0, reported by :meth:`ResNetBackbone.feature_geometry`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from typing import Mapping, Sequence

import torch
from torch import Tensor, nn

__all__ = [
    "FeatureGeometry",
    "ResNetBackbone",
    "resnet18_groupnorm",
    "small_resnet",
    "build_backbone",
    "convert_torchvision_state_dict",
    "load_torchvision_weights",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class FeatureGeometry:
    """Where feature-map cells sit in the input image.

    Cell ``(i, j)`` (row, column) covers the pixel centre ``u = offset + stride * j``,
    ``v = offset + stride * i`` in the OpenCV pixel convention (pixel centres at integers).
    """

    stride: int
    offset: float

    def output_size(self, height: int, width: int) -> tuple[int, int]:
        """Feature-map size ``(H', W')`` for an ``height x width`` input."""
        return _out_len(height, self.stride), _out_len(width, self.stride)


def _out_len(n: int, stride: int) -> int:
    # each stride-2 stage (kernel k, padding (k-1)//2) maps n -> ceil(n / 2)
    while stride > 1:
        n = (n + 1) // 2
        stride //= 2
    return n


def _norm(channels: int) -> nn.GroupNorm:
    """Diffusion Policy's BatchNorm replacement: ``GroupNorm(C // 16, C)`` (at least one group)."""
    return nn.GroupNorm(max(1, channels // 16), channels)


class BasicBlock(nn.Module):
    """torchvision's ResNet BasicBlock with GroupNorm (same attribute names)."""

    def __init__(self, in_channels: int, channels: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = _norm(channels)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(channels, channels, 3, stride=1, padding=1, bias=False)
        self.bn2 = _norm(channels)
        self.downsample: nn.Module | None = None
        if stride != 1 or in_channels != channels:
            self.downsample = nn.Sequential(
                nn.Conv2d(in_channels, channels, 1, stride=stride, bias=False), _norm(channels)
            )

    def forward(self, x: Tensor) -> Tensor:
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNetBackbone(nn.Module):
    """ResNet feature extractor (GroupNorm, no max-pool, no pooling/classifier head).

    Args:
        widths: channels of the four stages (ResNet-18: ``(64, 128, 256, 512)``); the stem has
            ``widths[0]`` channels.
        blocks: BasicBlocks per stage (ResNet-18: ``(2, 2, 2, 2)``).
        strides: stride of each stage's first block (ResNet-18: ``(1, 2, 2, 2)``), 1 or 2, with the
            stem's stride 2 always 16 in all (so the feature geometry is the same); ``(2, 2, 2, 1)``
            runs the first stage at a quarter of the pixels (the cheap CPU variant).
        normalize_input: subtract the ImageNet mean and divide by its std (what pretrained weights expect).

    Input: images ``(B, 3, H, W)``, float in [0, 1] (or uint8, converted). Output: ``(B, widths[-1], H', W')``
    with ``H' = ceil(H / 16)`` (5 for 76).
    """

    def __init__(
        self,
        widths: Sequence[int] = (64, 128, 256, 512),
        blocks: Sequence[int] = (2, 2, 2, 2),
        *,
        strides: Sequence[int] = (1, 2, 2, 2),
        normalize_input: bool = True,
    ) -> None:
        super().__init__()
        widths, blocks = tuple(int(w) for w in widths), tuple(int(b) for b in blocks)
        strides = tuple(int(s) for s in strides)
        if len(strides) != 4 or any(s not in (1, 2) for s in strides) or math.prod(strides) != 8:
            raise ValueError(f"strides: expected 4 stage strides of 1 or 2 multiplying to 8 (16 with the stem), got {strides}")
        self.strides = strides
        if len(widths) != 4 or any(w < 1 for w in widths):
            raise ValueError(f"widths: expected 4 positive channel counts, got {widths}")
        if len(blocks) != 4 or any(b < 1 for b in blocks):
            raise ValueError(f"blocks: expected 4 positive block counts, got {blocks}")
        self.widths, self.blocks = widths, blocks
        self.normalize_input = normalize_input
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.conv1 = nn.Conv2d(3, widths[0], 7, stride=2, padding=3, bias=False)
        self.bn1 = _norm(widths[0])
        self.relu = nn.ReLU(inplace=True)
        in_ch = widths[0]
        for k, (w, n) in enumerate(zip(widths, blocks)):
            stage = [BasicBlock(in_ch, w, stride=strides[k])]
            stage += [BasicBlock(w, w) for _ in range(n - 1)]
            setattr(self, f"layer{k + 1}", nn.Sequential(*stage))
            in_ch = w
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.GroupNorm):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    @property
    def out_channels(self) -> int:
        """Channels of the output feature map."""
        return self.widths[-1]

    @staticmethod
    def feature_geometry() -> FeatureGeometry:
        """Stride 16, offset 0: cell ``(i, j)`` is centred on pixel ``(u, v) = (16 j, 16 i)``."""
        return FeatureGeometry(stride=16, offset=0.0)

    def forward(self, images: Tensor) -> Tensor:
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"images: expected (B, 3, H, W), got {tuple(images.shape)}")
        if images.dtype == torch.uint8:
            images = images.to(self.conv1.weight.dtype) / 255.0
        x = images.to(self.conv1.weight.dtype)
        if self.normalize_input:
            x = (x - self.mean.to(x.dtype)) / self.std.to(x.dtype)
        # channels-last activations: oneDNN / cuDNN convolutions run faster in NHWC (a 2-core CPU
        # training step of the cpu-small backbone: 0.15 -> 0.11 s for 64 images); values are the same
        x = x.contiguous(memory_format=torch.channels_last)
        x = self.relu(self.bn1(self.conv1(x)))
        x = self.layer1(x)
        x = self.layer2(x)
        x = self.layer3(x)
        return self.layer4(x).contiguous()


def resnet18_groupnorm() -> ResNetBackbone:
    """ResNet-18 (GroupNorm, no max-pool): 512 channels, 5 x 5 cells on a 76 x 76 crop."""
    return ResNetBackbone((64, 128, 256, 512), (2, 2, 2, 2))


def small_resnet(widths: Sequence[int] = (16, 32, 64, 64)) -> ResNetBackbone:
    """A narrow one-block-per-stage ResNet for CPU training (same geometry as ResNet-18)."""
    return ResNetBackbone(widths, (1, 1, 1, 1))


_DROPPED_SUFFIXES = ("running_mean", "running_var", "num_batches_tracked")


def convert_torchvision_state_dict(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Map a torchvision ``resnet18`` state dict onto :class:`ResNetBackbone`'s keys.

    Keys keep their names (BatchNorm ``weight``/``bias`` are the GroupNorm affine parameters);
    BatchNorm running statistics and the classifier ``fc.*`` are dropped.
    """
    if not isinstance(state, Mapping):
        raise TypeError(f"state: expected a mapping of parameter names to tensors, got {type(state).__name__}")
    out = {}
    for key, value in state.items():
        if key.startswith("fc.") or key.endswith(_DROPPED_SUFFIXES):
            continue
        out[key] = value
    return out


def load_torchvision_weights(backbone: ResNetBackbone, source: str | os.PathLike | Mapping[str, Tensor]) -> None:
    """Load ImageNet (or any torchvision-format) ResNet weights into ``backbone``.

    Args:
        backbone: the module to fill (its widths must match the weights).
        source: a state dict, a path to a ``.safetensors`` / ``.pt`` / ``.pth`` file holding one,
            or the string ``"torchvision"`` to take ``ResNet18_Weights.IMAGENET1K_V1`` through
            torchvision (needs torchvision and its cached or downloadable weights).

    Raises:
        ValueError: missing or unexpected keys, or shape mismatches (the message lists them).
    """
    if isinstance(source, Mapping):
        state = dict(source)
    elif str(source) == "torchvision":
        try:
            import torchvision  # noqa: F401  (optional dependency)
            from torchvision.models import ResNet18_Weights, resnet18
        except ImportError as exc:  # pragma: no cover - depends on the environment
            raise ValueError(
                "source: 'torchvision' needs torchvision installed; pass a local weights file instead"
            ) from exc
        state = resnet18(weights=ResNet18_Weights.IMAGENET1K_V1).state_dict()  # pragma: no cover
    else:
        path = os.fspath(source)
        if not os.path.isfile(path):
            raise ValueError(f"source: no weights file at {path!r}")
        if path.endswith(".safetensors"):
            from safetensors.torch import load_file

            state = load_file(path)
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
            if isinstance(state, Mapping) and "state_dict" in state:
                state = state["state_dict"]
    state = convert_torchvision_state_dict(state)
    own = backbone.state_dict()
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    bad_shape = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or bad_shape:
        raise ValueError(
            "source: weights do not match the backbone: "
            f"missing {missing[:5]}{'...' if len(missing) > 5 else ''}, "
            f"unexpected {unexpected[:5]}{'...' if len(unexpected) > 5 else ''}, "
            f"shape mismatch {bad_shape[:5]}"
        )
    backbone.load_state_dict({k: v.to(own[k].dtype) for k, v in state.items()})


def build_backbone(
    widths: Sequence[int] = (64, 128, 256, 512),
    blocks: Sequence[int] = (2, 2, 2, 2),
    pretrained: str | os.PathLike | None = None,
    strides: Sequence[int] = (1, 2, 2, 2),
) -> ResNetBackbone:
    """A :class:`ResNetBackbone`, randomly initialised or loaded from ``pretrained`` (see
    :func:`load_torchvision_weights`)."""
    backbone = ResNetBackbone(widths, blocks, strides=strides)
    if pretrained:
        load_torchvision_weights(backbone, pretrained)
    return backbone
