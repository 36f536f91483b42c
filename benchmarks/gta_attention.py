"""GTAttention forward+backward against plain multi-head scaled-dot-product attention.

Both modules have the same batch, heads, tokens, head width and identical ``nn.Linear`` q/k/v/out
projections (the plain module copies GTAttention's weights); the only difference is GTA's work:
moving q/k/v to the world frame with each token's pose, folding the distance term into an extra
q/k channel, padding to a multiple of 8, and bringing the outputs back to each query's frame.
Timings are medians over interleaved repeats measured in one process; the script prints the
ratio GTA / plain per token count.

Run from the repository root::

    PYTHONPATH=. python benchmarks/gta_attention.py            # defaults: 2 threads, 64s+64v+64p, 8 heads
    PYTHONPATH=. python benchmarks/gta_attention.py --sizes 64 256 --repeats 5 --batch 8
    PYTHONPATH=. python benchmarks/gta_attention.py --sizes --decoder-memory 256 1024   # only the cache part

``--decoder-memory M ...`` also times ``--decoder-steps`` (default 10) inference passes of a
:class:`~geotok.nn.GeometricTransformerDecoder` over the same memory tokens (the flow-matching
sampler of RAVEN), once with the raw memory and once with ``decoder.prepare_memory(memory)``
computed once, and prints the speed-up of the cache.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
import torch.nn.functional as F
from torch import nn

from geotok.features import FeatureType
from geotok.groups import SE3
from geotok.nn import AttentionConfig, BlockConfig, FeedForwardConfig, GeometricTransformerDecoder, GTAttention
from geotok.tokens import GeometricTokens


class PlainAttention(nn.Module):
    """Standard multi-head attention with separate q/k/v/out projections, one SDPA call."""

    def __init__(self, dim: int, num_heads: int, head_dim: int) -> None:
        super().__init__()
        self.num_heads, self.head_dim = num_heads, head_dim
        inner = num_heads * head_dim
        self.q_proj = nn.Linear(dim, inner)
        self.k_proj = nn.Linear(dim, inner)
        self.v_proj = nn.Linear(dim, inner)
        self.out_proj = nn.Linear(inner, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, _ = x.shape
        h, d = self.num_heads, self.head_dim
        q = self.q_proj(x).view(b, n, h, d).transpose(1, 2)
        k = self.k_proj(x).view(b, n, h, d).transpose(1, 2)
        v = self.v_proj(x).view(b, n, h, d).transpose(1, 2)
        o = F.scaled_dot_product_attention(q, k, v)
        return self.out_proj(o.transpose(1, 2).reshape(b, n, h * d))


def _time(fn) -> tuple[float, float]:
    """Wall-clock and process CPU time of one call (CPU time is steadier on a shared machine)."""
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[64, 256, 1024], help="token counts N")
    parser.add_argument(
        "--decoder-memory", type=int, nargs="*", default=[], help="memory sizes for the decoder cache timing"
    )
    parser.add_argument("--decoder-steps", type=int, default=10, help="decoder passes per sample (cache timing)")
    parser.add_argument("--decoder-tokens", type=int, default=16, help="decoded tokens (cache timing)")
    parser.add_argument("--decoder-layers", type=int, default=4, help="decoder blocks (cache timing)")
    parser.add_argument("--batch", type=int, default=16, help="batch size B")
    parser.add_argument("--feature-type", default="64s+64v+64p", help="token feature type")
    parser.add_argument("--heads", type=int, default=8)
    parser.add_argument("--point-similarity", default="distance", choices=["distance", "dot"])
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats per module (interleaved)")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    parser.add_argument(
        "--translation-scale",
        type=float,
        default=0.5,
        help="std of the token positions (0.5: a tabletop scene in metres)",
    )
    parser.add_argument(
        "--flush-denormal",
        action="store_true",
        help="torch.set_flush_denormal(True): avoids slow subnormal floats when attention is very peaked",
    )
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    if args.flush_denormal:
        torch.set_flush_denormal(True)
    torch.manual_seed(0)
    dtype = getattr(torch, args.dtype)
    ft = FeatureType.parse(args.feature_type)
    gta = GTAttention(ft, num_heads=args.heads, point_similarity=args.point_similarity).to(dtype)
    plain = PlainAttention(ft.dim, args.heads, gta.head_type.dim).to(dtype)
    plain.load_state_dict({k: v for k, v in gta.state_dict().items() if k != "log_distance_scale"})
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, {args.dtype}, B={args.batch}, "
        f"type {ft} (dim {ft.dim}), {args.heads} heads of {gta.head_type} (width {gta.head_type.dim}), "
        f"point_similarity={args.point_similarity}, translation scale {args.translation_scale}, "
        f"flush_denormal={args.flush_denormal}, forward+backward, median of {args.repeats}"
    )
    header = ["N", "plain ms", "GTA ms", "ratio", "plain cpu ms", "GTA cpu ms", "cpu ratio"]
    widths = [6, 10, 10, 7, 13, 11, 10]
    print(" ".join(f"{h:>{w}}" for h, w in zip(header, widths)))
    for n in args.sizes:
        x = torch.randn(args.batch, n, ft.dim, dtype=dtype)
        poses = SE3.random((args.batch, n), translation_scale=args.translation_scale, dtype=dtype)
        tokens = GeometricTokens(x, poses, ft)

        def run_gta() -> None:
            gta.zero_grad(set_to_none=True)
            gta(tokens).features.sum().backward()

        def run_plain() -> None:
            plain.zero_grad(set_to_none=True)
            plain(x).sum().backward()

        for _ in range(args.warmup):
            run_plain()
            run_gta()
        t_plain: list[tuple[float, float]] = []
        t_gta: list[tuple[float, float]] = []
        for _ in range(args.repeats):  # interleaved, so load from other processes hits both alike
            t_plain.append(_time(run_plain))
            t_gta.append(_time(run_gta))
        mp, mg = (statistics.median(t[0] for t in ts) for ts in (t_plain, t_gta))
        cp, cg = (statistics.median(t[1] for t in ts) for ts in (t_plain, t_gta))
        row = [f"{n}", f"{mp * 1e3:.1f}", f"{mg * 1e3:.1f}", f"{mg / mp:.2f}", f"{cp * 1e3:.1f}", f"{cg * 1e3:.1f}"]
        row.append(f"{cg / cp:.2f}")
        print(" ".join(f"{v:>{w}}" for v, w in zip(row, widths)), flush=True)
    if args.decoder_memory:
        decoder_cache(args, ft, dtype)


def decoder_cache(args: argparse.Namespace, ft: FeatureType, dtype: torch.dtype) -> None:
    """``decoder-steps`` no-grad decoder passes: raw memory every pass vs ``prepare_memory`` once."""
    block = BlockConfig(AttentionConfig(args.heads), FeedForwardConfig(2 * ft.dim))
    dec = GeometricTransformerDecoder(ft, args.decoder_layers, config=block)
    dec = dec.to(dtype).eval()
    b, n, steps = args.batch, args.decoder_tokens, args.decoder_steps
    print(
        f"decoder cache: {args.decoder_layers} blocks, {n} decoded tokens, {steps} passes per sample, "
        f"inference (no grad), median of {args.repeats}"
    )
    header = ["M", "raw ms", "cached ms", "speed-up"]
    widths = [6, 10, 10, 9]
    print(" ".join(f"{h:>{w}}" for h, w in zip(header, widths)))
    for m in args.decoder_memory:
        poses = SE3.random((b, m), translation_scale=args.translation_scale, dtype=dtype)
        memory = GeometricTokens(torch.randn(b, m, ft.dim, dtype=dtype), poses, ft, torch.rand(b, m) > 0.1)
        tok_poses = SE3.random((b, 1), translation_scale=args.translation_scale, dtype=dtype).expand(b, n)
        tokens = GeometricTokens(torch.randn(b, n, ft.dim, dtype=dtype), tok_poses, ft)

        @torch.no_grad()
        def raw() -> None:
            for _ in range(steps):
                dec(tokens, memory)

        @torch.no_grad()
        def cached() -> None:
            cache = dec.prepare_memory(memory)
            for _ in range(steps):
                dec(tokens, cache)

        for _ in range(args.warmup):
            raw()
            cached()
        t_raw, t_cached = [], []
        for _ in range(args.repeats):
            t_raw.append(_time(raw)[0])
            t_cached.append(_time(cached)[0])
        mr, mc = statistics.median(t_raw), statistics.median(t_cached)
        row = [f"{m}", f"{mr * 1e3:.1f}", f"{mc * 1e3:.1f}", f"{mr / mc:.2f}"]
        print(" ".join(f"{v:>{w}}" for v, w in zip(row, widths)), flush=True)


if __name__ == "__main__":
    main()
