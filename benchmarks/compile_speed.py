"""torch.compile (inductor) against eager: GTAttention, the encoder stack and RAVEN's inference.

Each case is timed eager and compiled in one process, interleaved (load from other processes
hits both alike), after warm-up; the script prints the compile time, the medians and the ratio
eager / compiled (> 1: compiling is faster). Inference only (``torch.no_grad``), float32.

Run from the repository root::

    PYTHONPATH=.:examples/raven python benchmarks/compile_speed.py                  # CPU, 2 threads
    PYTHONPATH=.:examples/raven python benchmarks/compile_speed.py --device cuda --tokens 256 1024
    PYTHONPATH=.:examples/raven python benchmarks/compile_speed.py --cases attention --repeats 5
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable

import torch

from geotok.features import FeatureType
from geotok.groups import SE3
from geotok.nn import AttentionConfig, BlockConfig, GeometricTransformerEncoder, GTAttention
from geotok.tokens import GeometricTokens


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _tokens(ft: FeatureType, batch: int, n: int, device: str) -> GeometricTokens:
    gen = torch.Generator().manual_seed(n)
    poses = SE3.random((batch, n), generator=gen, translation_scale=0.5)
    t = GeometricTokens(torch.randn(batch, n, ft.dim, generator=gen), poses, ft, torch.rand(batch, n, generator=gen) < 0.9)
    return t.to(device)


def time_pair(eager: Callable[[], Any], compiled: Callable[[], Any], repeats: int, device: str) -> tuple[float, float, float]:
    """(compile seconds, eager median, compiled median), interleaved repeats after warm-up."""
    t0 = time.perf_counter()
    compiled()
    _sync(device)
    compile_s = time.perf_counter() - t0
    for _ in range(2):
        eager(), compiled()
    te, tc = [], []
    for _ in range(repeats):
        for fn, out in ((eager, te), (compiled, tc)):
            _sync(device)
            t = time.perf_counter()
            fn()
            _sync(device)
            out.append(time.perf_counter() - t)
    return compile_s, statistics.median(te), statistics.median(tc)


def raven_case(device: str) -> tuple[Callable[[], Any], Callable[[], Any]]:
    """RavenModel.sample on the tiny synthetic config of the tests (3 flow steps, 36 x 36 images)."""
    root = Path(__file__).resolve().parents[1]
    for p in (root / "examples" / "raven", root / "tests" / "raven"):
        sys.path.insert(0, str(p))
    from test_model_equivariance import make_model, random_obs, tiny_config

    cfg = tiny_config(1)
    model = make_model(cfg).float().to(device)
    obs = random_obs(cfg, 8, 0)
    obs = {k: {n: {f: (v.float() if v.is_floating_point() else v).to(device) for f, v in d.items()} for n, d in part.items()}
           for k, part in obs.items()}
    noise = torch.randn(model.noise_shape(8), device=device)
    run = lambda: model.sample(obs, noise=noise)  # noqa: E731
    return run, torch.compile(run, fullgraph=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--type", default="16s+16v+16p", help="token feature type")
    ap.add_argument("--heads", type=int, default=4)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--tokens", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--cases", nargs="+", default=["attention", "encoder", "raven"], choices=["attention", "encoder", "raven"])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ft = FeatureType.parse(args.type)
    dev = args.device
    print(f"torch {torch.__version__}, device {dev}"
          + (f" ({torch.cuda.get_device_name()})" if dev.startswith("cuda") else f", {args.threads} thread(s)")
          + f", float32, no_grad, batch {args.batch}, type {ft}, {args.heads} heads")
    print(f"{'case':<22}{'tokens':>7}{'compile s':>11}{'eager ms':>10}{'compiled ms':>13}{'eager/compiled':>16}")
    torch.manual_seed(0)
    with torch.no_grad():
        for case in args.cases:
            if case == "raven":
                eager, compiled = raven_case(dev)
                c, te, tc = time_pair(eager, compiled, args.repeats, dev)
                print(f"{'RavenModel.sample':<22}{'tiny':>7}{c:>11.1f}{te * 1e3:>10.2f}{tc * 1e3:>13.2f}{te / tc:>16.2f}")
                continue
            if case == "attention":
                module = GTAttention(ft, num_heads=args.heads).to(dev).eval()
                call = lambda m, x: m(x).features  # noqa: E731
            else:
                module = GeometricTransformerEncoder(ft, 2, BlockConfig(AttentionConfig(args.heads))).to(dev).eval()
                call = lambda m, x: m(x).features  # noqa: E731
            compiled_fn = torch.compile(lambda x: call(module, x), fullgraph=True)
            for n in args.tokens:
                x = _tokens(ft, args.batch, n, dev)
                c, te, tc = time_pair(lambda: call(module, x), lambda: compiled_fn(x), args.repeats, dev)
                name = "GTAttention" if case == "attention" else "Encoder (2 blocks)"
                print(f"{name:<22}{n:>7}{c:>11.1f}{te * 1e3:>10.2f}{tc * 1e3:>13.2f}{te / tc:>16.2f}")


if __name__ == "__main__":
    main()
