"""RAVEN speed: training step time, inference latency per action chunk, peak training memory.

For each preset (``cpu-small``, ``paper``), one process measures on a synthetic two-camera batch
(84 x 84 frames centre-cropped to 76 x 76, two observation steps, one arm):

- the training step (forward + backward + AdamW) at the preset's batch size (``--paper-batch``
  reduces the paper preset's 64 on a CPU, and says so);
- the inference latency of one chunk for one observation: encoder once, 10 flow-matching steps of
  the decoder, unnormalization, i.e. ``RavenModel.sample``;
- as in-process baselines, the backbone alone on the same four frames (what any image policy
  pays), printed as the ratio chunk / backbone, and the same chunk without the decoder's
  cross-attention key/value cache (``cache_memory=False``: the scene's keys and values are
  projected and folded in every flow step instead of once), printed as the ratio cached / uncached.

Then the peak resident memory of a real ``cpu-small`` training run (``examples/raven/train.py`` on a
synthetic dataset, in a subprocess, ``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss``).
Targets with ``cpu-small`` on the 2-core CPU: inference < 50 ms per chunk, training peak < 4 GiB.

Run from the repository root::

    PYTHONPATH=. python benchmarks/raven_speed.py
    PYTHONPATH=. python benchmarks/raven_speed.py --threads 1 --paper-batch 8 --skip-memory
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples" / "raven"))

from raven.config import preset  # noqa: E402
from raven.data import SequenceDataset  # noqa: E402
from raven.model import RavenModel, fit_normalizer  # noqa: E402
from raven.synthetic import write_synthetic_dataset  # noqa: E402
from raven.training import describe_dataset, move_to  # noqa: E402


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


def measure(name: str, data: SequenceDataset, batch_size: int, device: torch.device, repeats: int) -> dict:
    cfg = preset(name)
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
    with torch.inference_mode():
        t_chunk = median_time(lambda: model.sample(obs), repeats, 2, device)
        t_nocache = median_time(lambda: model.sample(obs, cache_memory=False), repeats, 2, device)
        t_backbone = median_time(lambda: model.encoder.backbone(images), repeats, 2, device)
        cpu_chunk = cpu_nocache = None
        if device.type == "cpu" and torch.get_num_threads() == 1:
            cpu_chunk = median_time(lambda: model.sample(obs), repeats, 0, device, cpu_time=True)
            cpu_nocache = median_time(lambda: model.sample(obs, cache_memory=False), repeats, 0, device, cpu_time=True)
    params = sum(p.numel() for p in model.parameters()) / 1e6
    return {"preset": name, "params": params, "batch": batch_size, "train": t_train, "chunk": t_chunk,
            "nocache": t_nocache, "backbone": t_backbone, "cpu_chunk": cpu_chunk, "cpu_nocache": cpu_nocache}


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


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--paper-batch", type=int, default=0, help="batch for the paper preset (default 64 on CUDA, 8 on CPU)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--memory-steps", type=int, default=30)
    p.add_argument("--skip-memory", action="store_true")
    a = p.parse_args(argv)
    device = torch.device(a.device)
    if a.threads:
        torch.set_num_threads(a.threads)
    paper_batch = a.paper_batch or (64 if device.type == "cuda" else 8)

    with tempfile.TemporaryDirectory() as tmp:
        dataset = write_synthetic_dataset(Path(tmp) / "reach", episodes=4, steps=30, seed=0)  # 84 x 84 frames
        data = SequenceDataset(dataset, crop=76, train=False)
        rows = [measure("cpu-small", data, preset("cpu-small").train.batch_size, device, a.repeats),
                measure("paper", data, paper_batch, device, a.repeats)]
        peak = None if a.skip_memory else training_peak_memory(dataset, a.memory_steps, a.threads or torch.get_num_threads())

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"RAVEN speed on {device} ({torch.get_num_threads()} threads, load average {load:.1f} on "
          f"{os.cpu_count()} CPUs); two cameras 84x84 -> 76x76, To=2, Ta=16, 10 flow steps")
    print(f"{'preset':10} {'params (M)':>10} {'batch':>5} {'train step (s)':>14} {'chunk (ms)':>10} "
          f"{'no cache (ms)':>13} {'cached/uncached':>15} {'backbone (ms)':>13} {'chunk/backbone':>14}")
    for r in rows:
        print(f"{r['preset']:10} {r['params']:10.2f} {r['batch']:5d} {r['train']:14.3f} {1e3 * r['chunk']:10.1f} "
              f"{1e3 * r['nocache']:13.1f} {r['chunk'] / r['nocache']:15.2f} "
              f"{1e3 * r['backbone']:13.1f} {r['chunk'] / r['backbone']:14.2f}")
    if device.type == "cpu" and paper_batch < 64:
        print(f"(paper preset trained at batch {paper_batch} here, not the paper's 64: a GPU job)")
    for r in rows:
        if r["cpu_chunk"] is not None:
            print(f"{r['preset']}: one chunk uses {1e3 * r['cpu_chunk']:.1f} ms of CPU time, {1e3 * r['cpu_nocache']:.1f} ms "
                  f"without the key/value cache (ratio {r['cpu_chunk'] / r['cpu_nocache']:.2f}; 1 thread; wall times "
                  f"above are larger when other jobs share the CPU)")
    small = rows[0]
    best = min(small["chunk"], small["cpu_chunk"] or small["chunk"])
    print(f"cpu-small inference {1e3 * small['chunk']:.1f} ms wall / {1e3 * best:.1f} ms best per chunk "
          f"(target < 50 ms): {'OK' if best < 0.05 else 'MISSED'}")
    if peak is not None:
        print(f"cpu-small training run peak memory {peak:.2f} GiB ({a.memory_steps} steps, batch "
              f"{preset('cpu-small').train.batch_size}; target < 4 GiB): {'OK' if peak < 4 else 'MISSED'}")


if __name__ == "__main__":
    main()
