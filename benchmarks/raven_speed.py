"""RAVEN speed: training step time, inference latency per action chunk, peak training memory.

For each preset (``cpu-small``, ``paper``), one process measures on a synthetic two-camera batch
(84 x 84 frames centre-cropped to 76 x 76, the preset's observation steps, one arm):

- the training step (forward + backward + AdamW) at the preset's batch size (``--paper-batch``
  reduces the paper preset's 64 on a CPU, and says so);
- the inference latency of one chunk for one observation: encoder once, 10 flow-matching steps of
  the decoder, unnormalization, i.e. ``RavenModel.sample``;
- as in-process baselines, the backbone alone on the same four frames (what any image policy
  pays), printed as the ratio chunk / backbone, and the same chunk without the decoder's
  cross-attention key/value cache (``cache_memory=False``: the scene's keys and values are
  projected and folded in every flow step instead of once), printed as the ratio cached / uncached.

- the same chunk with today's (2026-12-17) ``GeometricLayerNorm`` restored in the same process (a copy of its
  per-group loop is kept below as the baseline), printed as the ratio new / old: the layer now normalizes all its
  channel groups in one pass;
- with ``--compile``, the chunk with the inference path compiled (``RavenModel.compile_inference``, inductor)
  against the same weights eager, interleaved after the compile, with the compile time and the largest difference;
- with ``--onnx``, the chunk exported to ONNX (:mod:`raven.export`) and run with onnxruntime (same threads), as
  the ratio onnx / eager, after checking that both agree within 1e-4.

Then the peak resident memory of a real ``cpu-small`` training run (``examples/raven/train.py`` on a
synthetic dataset, in a subprocess, ``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss``).
Targets with ``cpu-small`` on the 2-core CPU: inference < 50 ms per chunk, training peak < 4 GiB.

Run from the repository root::

    PYTHONPATH=. python benchmarks/raven_speed.py
    PYTHONPATH=. python benchmarks/raven_speed.py --threads 1 --paper-batch 8 --skip-memory
"""

from __future__ import annotations

import argparse
import copy
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import contextlib

import torch
import torch.nn.functional as F

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples" / "raven"))

from raven.config import preset  # noqa: E402
from raven.data import SequenceDataset  # noqa: E402
from raven.model import RavenModel, fit_normalizer  # noqa: E402
from raven.synthetic import write_synthetic_dataset  # noqa: E402
from raven.training import describe_dataset, move_to  # noqa: E402

from geotok.nn import GeometricLayerNorm  # noqa: E402


def _legacy_normalize(self, x):
    """GeometricLayerNorm._normalize as of 2026-12-17 (one pass per channel group): the baseline."""
    ft = self.feature_type
    parts = []
    if ft.scalars:
        parts.append(F.layer_norm(x[..., : ft.scalars], (ft.scalars,), self.scalar_weight, self.scalar_bias, self.eps))
    for idx, (start, m, w) in enumerate(self._groups):
        block = x[..., start : start + m * w].unflatten(-1, (m, w))
        rms = (block.square().sum(dim=-1).mean(dim=-1, keepdim=True) + self.eps).rsqrt()
        y = block * rms[..., None]
        if self.elementwise_affine:
            y = y * self.gains[idx].to(y.dtype)[:, None]
        parts.append(y.flatten(-2))
    if not parts:
        return x
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)


@contextlib.contextmanager
def legacy_layer_norm():
    """Run GeometricLayerNorm as it was on 2026-12-17 inside the block."""
    new = GeometricLayerNorm._normalize
    GeometricLayerNorm._normalize = _legacy_normalize
    try:
        yield
    finally:
        GeometricLayerNorm._normalize = new


def interleaved(fns: dict, repeats: int, warmup: int, device: torch.device, cpu_time: bool = False) -> dict:
    """Median seconds per call of each function, the calls interleaved (a shared machine's load hits all alike);
    with ``cpu_time``, this process's CPU seconds (one thread: what other jobs on the machine do not inflate)."""
    clock = time.process_time if cpu_time else time.perf_counter
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    times: dict = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            _sync(device)
            t = clock()
            fn()
            _sync(device)
            times[k].append(clock() - t)
    return {k: statistics.median(v) for k, v in times.items()}


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def median_time(fn, repeats: int, warmup: int, device: torch.device, cpu_time: bool = False) -> float:
    """Median wall-clock seconds per call (or, with ``cpu_time``, this process's CPU seconds, which a
    machine shared with other jobs does not inflate; meaningful with one thread)."""
    clock = time.process_time if cpu_time else time.perf_counter
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        _sync(device)
        t = clock()
        fn()
        _sync(device)
        times.append(clock() - t)
    return statistics.median(times)


def measure(name: str, dataset: Path, batch_size: int, device: torch.device, repeats: int,
            onnx_dir: str | None = None, compile: bool = False) -> dict:
    cfg = preset(name)
    data = SequenceDataset(dataset, crop=76, train=False, obs_steps=cfg.model.n_obs_steps)  # the preset's history
    describe_dataset(cfg, data)
    torch.manual_seed(0)
    model = RavenModel(cfg)
    fit_normalizer(model, data)
    model.to(device)
    batch = move_to(torch.utils.data.default_collate([data[i % len(data)] for i in range(batch_size)]), device)
    one = move_to(torch.utils.data.default_collate([data[0]]), device)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def train_step():
        loss = model.compute_loss(batch)["loss"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    model.train()
    heavy = name == "paper" and device.type == "cpu"
    t_train = median_time(train_step, 2 if heavy else repeats, 1, device)
    model.eval()
    obs = one["obs"]
    images = torch.cat([obs["cameras"][c]["rgb"].flatten(0, 1) for c in cfg.model.cameras], 0)
    with torch.no_grad():
        t_chunk = median_time(lambda: model.sample(obs), repeats, 2, device)
        t_nocache = median_time(lambda: model.sample(obs, cache_memory=False), repeats, 2, device)
        t_backbone = median_time(lambda: model.encoder.backbone(images), repeats, 2, device)

        def legacy_chunk():
            with legacy_layer_norm():
                model.sample(obs)

        one_thread_cpu = device.type == "cpu" and torch.get_num_threads() == 1
        versus = interleaved({"new": lambda: model.sample(obs), "old": legacy_chunk}, repeats, 2, device,
                             cpu_time=one_thread_cpu)
        cpu_chunk = cpu_nocache = None
        if device.type == "cpu" and torch.get_num_threads() == 1:
            cpu_chunk = median_time(lambda: model.sample(obs), repeats, 0, device, cpu_time=True)
            cpu_nocache = median_time(lambda: model.sample(obs, cache_memory=False), repeats, 0, device, cpu_time=True)
        compiled = measure_compiled(model, obs, repeats, device) if compile else None
    onnx = None
    if onnx_dir is not None and device.type == "cpu":
        onnx = measure_onnx(model, obs, Path(onnx_dir) / f"{name}.onnx", repeats)
    params = sum(p.numel() for p in model.parameters()) / 1e6
    return {"preset": name, "params": params, "batch": batch_size, "train": t_train, "chunk": t_chunk,
            "nocache": t_nocache, "backbone": t_backbone, "cpu_chunk": cpu_chunk, "cpu_nocache": cpu_nocache,
            "norm_new": versus["new"], "norm_old": versus["old"], "onnx": onnx, "compiled": compiled}


def measure_compiled(model: RavenModel, obs: dict, repeats: int, device: torch.device) -> dict:
    """The chunk with ``RavenModel.compile_inference`` (inductor) against the same weights eager, interleaved in this
    process after the compile, on the same start noise; and the largest difference of the two samples."""
    fast = copy.deepcopy(model)
    fast.compile_inference()
    noise = torch.randn(model.noise_shape(1), generator=torch.Generator().manual_seed(0)).to(device, model.dtype)
    t = time.perf_counter()
    fast.sample(obs, noise=noise)
    compile_s = time.perf_counter() - t
    diff = float((fast.sample(obs, noise=noise) - model.sample(obs, noise=noise)).abs().max())
    times = interleaved({"eager": lambda: model.sample(obs, noise=noise), "compiled": lambda: fast.sample(obs, noise=noise)},
                        repeats, 2, device)
    return {"compile_s": compile_s, "max_abs_diff": diff, **times}


def measure_onnx(model: RavenModel, obs: dict, path: Path, repeats: int) -> dict:
    """Export the chunk, check it, and time onnxruntime against eager in the same process (interleaved)."""
    from raven.export import RavenInference, _ort_session, _run, export_onnx, flatten_history, input_names

    history = {"cameras": {c: {k: (v if k == "rgb" else v.double()) for k, v in d.items()} for c, d in obs["cameras"].items()},
               "robots": {r: {k: v.double() for k, v in d.items()} for r, d in obs["robots"].items()}}
    t = time.perf_counter()
    check = export_onnx(model, path, [history])
    export_s = time.perf_counter() - t
    session = _ort_session(path, torch.get_num_threads())
    wrapper = RavenInference(model).eval()
    flat = flatten_history(history, model.config)
    noise = torch.randn(model.noise_shape(1), dtype=model.dtype)
    names = input_names(model.config)
    with torch.no_grad():
        times = interleaved({"eager": lambda: wrapper(*flat, noise), "onnx": lambda: _run(session, names, flat + [noise])},
                            repeats, 2, torch.device("cpu"))
    return {"export_s": export_s, "max_abs_diff": check["max_abs_diff"], **times}


def training_peak_memory(dataset: Path, steps: int, threads: int) -> float:
    """Peak RSS (GiB) of a cpu-small ``train.py`` run in a subprocess."""
    with tempfile.TemporaryDirectory() as runs:
        cmd = [sys.executable, str(ROOT / "examples" / "raven" / "train.py"), "--dataset", str(dataset),
               "--preset", "cpu-small", "--train.steps", str(steps), "--train.runs_dir", runs,
               "--train.progress", "false", "--train.val_every", str(steps), "--train.checkpoint_every", str(steps),
               "--train.threads", str(threads)]  # fmt: skip
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
    return resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20  # kB -> GiB on Linux


def print_versus_eager(rows: list[dict], key: str, setup: str, name: str, note: str = "") -> None:
    """The table of the presets measured against eager under ``key`` (``onnx``, ``compiled``): the seconds to set it
    up (``{setup}_s``), the largest difference from eager, both times per chunk and their ratio."""
    found = [(r["preset"], r[key]) for r in rows if r[key]]
    if not found:
        return
    cols = [f"{setup} (s)", f"max |{key} - eager|", "eager (ms)", f"{name} (ms)", f"{key}/eager"]
    print(f"\n{'preset':10} " + " ".join(f"{c:>{len(c)}}" for c in cols) + note)
    for preset, m in found:
        values = [f"{m[setup + '_s']:.1f}", f"{m['max_abs_diff']:.2e}", f"{1e3 * m['eager']:.1f}", f"{1e3 * m[key]:.1f}",
                  f"{m[key] / m['eager']:.2f}"]
        print(f"{preset:10} " + " ".join(f"{v:>{len(c)}}" for v, c in zip(values, cols)))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--paper-batch", type=int, default=0, help="batch for the paper preset (default 64 on CUDA, 8 on CPU)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--memory-steps", type=int, default=30)
    p.add_argument("--skip-memory", action="store_true")
    p.add_argument("--onnx", action="store_true", help="also export each preset to ONNX and time onnxruntime (CPU)")
    p.add_argument("--presets", default="cpu-small,paper", help="comma-separated presets to measure")
    p.add_argument("--compile", action="store_true",
                   help="also time each chunk with the inference path compiled (RavenModel.compile_inference, inductor)")
    a = p.parse_args(argv)
    device = torch.device(a.device)
    if a.threads:
        torch.set_num_threads(a.threads)
    paper_batch = a.paper_batch or (64 if device.type == "cuda" else 8)

    with tempfile.TemporaryDirectory() as tmp:
        dataset = write_synthetic_dataset(Path(tmp) / "reach", episodes=4, steps=30, seed=0)  # 84 x 84 frames
        onnx_dir = tmp if a.onnx else None
        rows = [measure(n, dataset, paper_batch if n == "paper" else preset(n).train.batch_size, device, a.repeats, onnx_dir,
                        a.compile)
                for n in a.presets.split(",")]
        peak = None if a.skip_memory else training_peak_memory(dataset, a.memory_steps, a.threads or torch.get_num_threads())

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"RAVEN speed on {device} ({torch.get_num_threads()} threads, load average {load:.1f} on "
          f"{os.cpu_count()} CPUs); two cameras 84x84 -> 76x76, Ta=16, each preset's observation and flow steps")
    print(f"{'preset':10} {'params (M)':>10} {'batch':>5} {'train step (s)':>14} {'chunk (ms)':>10} "
          f"{'no cache (ms)':>13} {'cached/uncached':>15} {'backbone (ms)':>13} {'chunk/backbone':>14}")
    for r in rows:
        print(f"{r['preset']:10} {r['params']:10.2f} {r['batch']:5d} {r['train']:14.3f} {1e3 * r['chunk']:10.1f} "
              f"{1e3 * r['nocache']:13.1f} {r['chunk'] / r['nocache']:15.2f} "
              f"{1e3 * r['backbone']:13.1f} {r['chunk'] / r['backbone']:14.2f}")
    kind = "CPU time" if device.type == "cpu" and torch.get_num_threads() == 1 else "wall"
    print(f"\n{'preset':10} {'chunk, norm of 2026-12-17 (ms)':>31} {'chunk, fused norm (ms)':>22} {'new/old':>8}  ({kind})")
    for r in rows:
        print(f"{r['preset']:10} {1e3 * r['norm_old']:31.1f} {1e3 * r['norm_new']:22.1f} {r['norm_new'] / r['norm_old']:8.2f}")
    print_versus_eager(rows, "onnx", "export", "onnxruntime")
    print_versus_eager(rows, "compiled", "compile", "compiled", note="  (wall, interleaved)")
    if device.type == "cpu" and paper_batch < 64 and any(r["preset"] == "paper" for r in rows):
        print(f"(paper preset trained at batch {paper_batch} here, not the paper's 64: a GPU job)")
    for r in rows:
        if r["cpu_chunk"] is not None:
            print(f"{r['preset']}: one chunk uses {1e3 * r['cpu_chunk']:.1f} ms of CPU time, {1e3 * r['cpu_nocache']:.1f} ms "
                  f"without the key/value cache (ratio {r['cpu_chunk'] / r['cpu_nocache']:.2f}; 1 thread; wall times "
                  f"above are larger when other jobs share the CPU)")
    targets = {"cpu-small": 0.020, "paper": 0.250}  # issue 17: wall per chunk on the 2-core CPU
    for r in rows:
        if r["preset"] in targets:
            best = min(r["chunk"], r["cpu_chunk"] or r["chunk"])
            goal = targets[r["preset"]]
            print(f"{r['preset']} inference {1e3 * r['chunk']:.1f} ms wall / {1e3 * best:.1f} ms best per chunk eager "
                  f"(target <= {1e3 * goal:.0f} ms on 2 cores): {'OK' if best <= goal else 'MISSED'}")
            if r["compiled"]:
                fast = r["compiled"]["compiled"]
                print(f"{r['preset']} inference compiled {1e3 * fast:.1f} ms wall per chunk: {'OK' if fast <= goal else 'MISSED'}")
            if r["onnx"]:
                fast = r["onnx"]["onnx"]
                print(f"{r['preset']} inference exported, onnxruntime {1e3 * fast:.1f} ms wall per chunk: "
                      f"{'OK' if fast <= goal else 'MISSED'}")
    if peak is not None:
        print(f"cpu-small training run peak memory {peak:.2f} GiB ({a.memory_steps} steps, batch "
              f"{preset('cpu-small').train.batch_size}; target < 4 GiB): {'OK' if peak < 4 else 'MISSED'}")


if __name__ == "__main__":
    main()
