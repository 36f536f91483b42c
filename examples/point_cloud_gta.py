"""An SE(3)-equivariant point-cloud transformer with GTA, outside RAVEN.

Each point cloud is cut into patches (farthest-point-sampled centres, nearest neighbours); every
patch becomes a geometric token posed at its *local PCA frame* (origin at the patch centroid,
axes along the principal directions, signs fixed by the third moments) whose canonical features
come from a small PointNet on the patch's points expressed in that frame. A GTA encoder mixes the
tokens and :class:`~geotok.nn.GlobalPool` returns world-frame outputs: here the apex (a point) and
the axis (a vector) of a cone.

Because every step is equivariant, a model trained only on cones in one pose predicts correctly
for cones in any pose. The script trains briefly on upright cones, evaluates on upright and on
randomly moved cones, and checks equivariance with :func:`geotok.testing.assert_equivariant`::

    PYTHONPATH=. python examples/point_cloud_gta.py --steps 300
    PYTHONPATH=. python examples/point_cloud_gta.py --model e3nn      # with an e3nn head
    PYTHONPATH=. python examples/point_cloud_gta.py --model plain     # the non-equivariant PointNet

``--model plain`` is the starting point of the tutorial ``docs/tutorials/equivariant_point_cloud.rst``
(a PointNet on raw coordinates, which fails on moved cones); ``--model e3nn`` replaces the last
steps by an e3nn equivariant block on the tokens' world-frame features
(:class:`geotok.interop.e3nn.E3nnTokenLayer`) before the pool.
"""

from __future__ import annotations

import argparse
import math

import torch
from torch import Tensor, nn

from geotok.features import FeatureType
from geotok.groups import SE3
from geotok.nn import AttentionConfig, BlockConfig, GeometricTransformerEncoder, GlobalPool
from geotok.testing import check_equivariance, rotate_vectors, transform_points
from geotok.tokens import GeometricTokens

# ----------------------------------------------------------------------------------------------
# patches and local frames (all invariant or equivariant by construction)
# ----------------------------------------------------------------------------------------------


def farthest_point_sampling(points: Tensor, k: int) -> Tensor:
    """Indices ``(B, k)`` of ``k`` spread-out points of ``points`` ``(B, P, 3)``, starting at index 0.

    Only distances are used, so the choice is the same for a moved cloud.
    """
    b, p, _ = points.shape
    idx = torch.zeros(b, k, dtype=torch.long, device=points.device)
    dist = torch.full((b, p), math.inf, dtype=points.dtype, device=points.device)
    last = points[:, 0]
    for i in range(1, k):
        dist = torch.minimum(dist, (points - last[:, None]).square().sum(-1))
        idx[:, i] = dist.argmax(-1)
        last = points[torch.arange(b), idx[:, i]]
    return idx


def gather_patches(points: Tensor, num_patches: int, patch_size: int) -> Tensor:
    """Patches ``(B, M, K, 3)``: the ``K`` nearest neighbours of ``M`` farthest-point centres."""
    b = points.shape[0]
    centres = points[torch.arange(b)[:, None], farthest_point_sampling(points, num_patches)]  # (B, M, 3)
    d = (centres[:, :, None] - points[:, None]).square().sum(-1)  # (B, M, P)
    nn_idx = d.topk(patch_size, dim=-1, largest=False).indices  # (B, M, K)
    return points[torch.arange(b)[:, None, None], nn_idx]


def pca_frames(patches: Tensor) -> SE3:
    """Local frames ``(B, M)`` of patches ``(B, M, K, 3)``: centroid + principal axes.

    The axes are the eigenvectors of the covariance (largest variance first); each of the first two
    is oriented so that the third moment of the points along it is positive, and the third is their
    cross product, so the frame is a rotation that moves with the patch: ``frame(g.x) = g @ frame(x)``
    (for patches without symmetric moments, which is the generic case).
    """
    centroid = patches.mean(-2)
    x = patches - centroid[..., None, :]
    cov = x.transpose(-1, -2) @ x / x.shape[-2]
    _, vecs = torch.linalg.eigh(cov)  # ascending eigenvalues
    e1, e2 = vecs[..., :, 2], vecs[..., :, 1]
    e1 = e1 * torch.sign(((x @ e1[..., None]).squeeze(-1) ** 3).sum(-1))[..., None]
    e2 = e2 * torch.sign(((x @ e2[..., None]).squeeze(-1) ** 3).sum(-1))[..., None]
    e3 = torch.linalg.cross(e1, e2)
    return SE3.unchecked(torch.stack([e1, e2, e3], dim=-1), centroid)


class PatchTokenizer(nn.Module):
    """Point cloud ``(B, P, 3)`` -> geometric tokens ``(B, M)`` posed at the patches' PCA frames.

    The canonical features are a PointNet (shared MLP + max-pool) of the patch's points written in
    the patch's own frame, hence invariant under any rigid motion of the cloud.
    """

    def __init__(self, feature_type: FeatureType, num_patches: int = 16, patch_size: int = 32, hidden: int = 64):
        super().__init__()
        self.feature_type = feature_type
        self.num_patches, self.patch_size = num_patches, patch_size
        self.point_mlp = nn.Sequential(nn.Linear(3, hidden), nn.GELU(), nn.Linear(hidden, hidden))
        self.to_features = nn.Linear(hidden, feature_type.dim)

    def forward(self, points: Tensor) -> GeometricTokens:
        patches = gather_patches(points, self.num_patches, self.patch_size)
        frames = pca_frames(patches)
        local = frames.inverse().unsqueeze(-1).transform_points(patches)  # (B, M, K, 3), canonical
        features = self.to_features(self.point_mlp(local).amax(dim=-2))
        return GeometricTokens(features, frames, self.feature_type)


class PlainPointNet(nn.Module):
    """The non-equivariant starting point: a PointNet on raw world coordinates -> (apex, axis)."""

    def __init__(self, hidden: int = 128):
        super().__init__()
        self.point_mlp = nn.Sequential(nn.Linear(3, hidden), nn.GELU(), nn.Linear(hidden, hidden), nn.GELU())
        self.head = nn.Linear(hidden, 6)

    def forward(self, points: Tensor) -> tuple[Tensor, Tensor]:
        out = self.head(self.point_mlp(points).amax(dim=-2))
        return out[..., :3], out[..., 3:]


def e3nn_head(feature_type: FeatureType, out_type: FeatureType) -> nn.Module:
    """An e3nn block on world-frame token features: Linear -> Gate -> Linear (SO(3)-equivariant).

    Wrapped by :class:`~geotok.interop.e3nn.E3nnTokenLayer`, which moves the tokens' features to
    the world (points relative to the tokens' mean origin) and back, it is SE(3)-equivariant.
    """
    from e3nn import nn as e3nn_nn, o3

    from geotok.interop.e3nn import E3nnTokenLayer, irreps_from_feature_type

    gate = e3nn_nn.Gate("16x0e", [torch.nn.functional.silu], "8x0e", [torch.sigmoid], "8x1o")
    block = nn.Sequential(
        o3.Linear(irreps_from_feature_type(feature_type), gate.irreps_in),
        gate,
        o3.Linear(gate.irreps_out, irreps_from_feature_type(out_type)),
    )
    return E3nnTokenLayer(block, feature_type, out_type)


class PointCloudGTA(nn.Module):
    """Tokenizer -> GTA encoder -> [e3nn head] -> global pool -> (point ``(B, 3)``, vector ``(B, 3)``) in the world frame.

    With ``head="e3nn"`` an e3nn block maps every token to one vector and one point (world frame)
    before the pool; with ``head="pool"`` the pool reads the encoder's first vector and point.
    """

    def __init__(
        self, feature_type: FeatureType = FeatureType(32, 8, 8), num_layers: int = 2, num_heads: int = 4, head: str = "pool"
    ):
        super().__init__()
        if head not in ("pool", "e3nn"):
            raise ValueError(f"head: expected 'pool' or 'e3nn', got {head!r}")
        self.tokenizer = PatchTokenizer(feature_type)
        self.encoder = GeometricTransformerEncoder(feature_type, num_layers, BlockConfig(AttentionConfig(num_heads)))
        out_type = FeatureType(vectors=1, points=1) if head == "e3nn" else feature_type
        self.head = e3nn_head(feature_type, out_type) if head == "e3nn" else nn.Identity()
        self.pool = GlobalPool(out_type, return_parts=True)

    def forward(self, points: Tensor) -> tuple[Tensor, Tensor]:
        parts = self.pool(self.head(self.encoder(self.tokenizer(points))))
        return parts.points[..., 0, :], parts.vectors[..., 0, :]


# ----------------------------------------------------------------------------------------------
# a toy task: find the apex and the axis of a cone
# ----------------------------------------------------------------------------------------------


def make_cones(batch: int, num_points: int, generator: torch.Generator, moved: bool, dtype=torch.float32):
    """Cones with the apex at the origin and the axis along +z, optionally moved by random ``g``.

    Returns ``(points (B, P, 3), apex (B, 3), axis (B, 3))``.
    """
    h = torch.rand(batch, num_points, generator=generator, dtype=torch.float64).sqrt()  # uniform on the surface
    phi = torch.rand(batch, num_points, generator=generator, dtype=torch.float64) * 2 * math.pi
    radius = 0.3 + 0.3 * torch.rand(batch, 1, generator=generator, dtype=torch.float64)
    points = torch.stack([radius * h * phi.cos(), radius * h * phi.sin(), h], dim=-1)
    points = points + 0.005 * torch.randn(points.shape, generator=generator, dtype=torch.float64)
    apex = torch.zeros(batch, 3, dtype=torch.float64)
    axis = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(batch, 3)
    if moved:
        g = SE3.random((batch,), generator=generator, translation_scale=2.0, dtype=torch.float64)
        points = g.unsqueeze(-1).transform_points(points)
        apex, axis = g.translation, g.transform_vectors(axis)
    return points.to(dtype), apex.to(dtype), axis.to(dtype)


def loss_fn(model: nn.Module, points: Tensor, apex: Tensor, axis: Tensor) -> Tensor:
    pred_apex, pred_axis = model(points)
    return (pred_apex - apex).square().sum(-1).mean() + (pred_axis - axis).square().sum(-1).mean()


def main() -> None:
    parser = argparse.ArgumentParser(description="SE(3)-equivariant point-cloud GTA on a toy cone task")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--points", type=int, default=256)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--model", choices=["gta", "e3nn", "plain"], default="gta",
                        help="gta: geotok layers; e3nn: geotok layers with an e3nn head; plain: a non-equivariant PointNet")
    args = parser.parse_args()

    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    model = PlainPointNet() if args.model == "plain" else PointCloudGTA(head="e3nn" if args.model == "e3nn" else "pool")
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    for step in range(args.steps):
        loss = loss_fn(model, *make_cones(args.batch, args.points, gen, moved=False))  # upright cones only
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 50 == 0 or step == args.steps - 1:
            print(f"step {step:4d}  loss {loss.item():.4f}")

    model.eval()
    with torch.no_grad():
        upright = loss_fn(model, *make_cones(64, args.points, gen, moved=False)).item()
        moved = loss_fn(model, *make_cones(64, args.points, gen, moved=True)).item()
    print(f"test loss, upright cones: {upright:.4f}; randomly moved cones (never seen): {moved:.4f}")

    # the equivariance check: move the input cloud by g, the apex moves by g and the axis rotates
    points, _, _ = make_cones(4, args.points, gen, moved=True, dtype=torch.float64)
    report = check_equivariance(
        model.double(), (points,), transform_points, (transform_points, rotate_vectors), n_samples=3
    )
    print(f"equivariance check {'passed' if report.passed else 'FAILED'}: max abs error {report.max_abs_error:.2e} "
          f"over {report.n_samples} random g")


if __name__ == "__main__":
    main()
