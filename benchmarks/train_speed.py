"""Training step time of RAVEN vs the Diffusion Policy baseline: same batch, same backbone, one process.

    python benchmarks/train_speed.py                       # paper presets, batch 8 on a CPU (says so)
    python benchmarks/train_speed.py --batch-size 64       # the paper's batch (a GPU job)
    python benchmarks/train_speed.py --preset cpu-small

Both models see the same synthetic two-camera batch (84 x 84 frames cropped to 76 x 76, two observation
steps, 16 action steps) and run forward + backward + AdamW step. The paper reports RAVEN's whole pipeline
at 0.85x Diffusion Policy's time; the printed ratio is RAVEN / baseline per training step (< 1 = RAVEN faster).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples" / "raven"))

from raven.baseline.diffpo import DiffPoConfig, DiffusionPolicyModel, fit_diffpo_normalizer  # noqa: E402
from raven.config import preset  # noqa: E402
from raven.data import SequenceDataset  # noqa: E402
from raven.model import RavenModel, fit_normalizer  # noqa: E402
from raven.synthetic import write_synthetic_dataset  # noqa: E402


def time_steps(model: torch.nn.Module, batch: dict, steps: int, warmup: int, device: torch.device) -> list[float]:
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    times = []
    for k in range(warmup + steps):
        if device.type == "cuda":
            torch.cuda.synchronize()
        start = time.perf_counter()
        loss = model.compute_loss(batch)["loss"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        if k >= warmup:
            times.append(time.perf_counter() - start)
    return times


def to_device(x, device):
    if isinstance(x, dict):
        return {k: to_device(v, device) for k, v in x.items()}
    return x.to(device) if torch.is_tensor(x) else x


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="paper", choices=["paper", "cpu-small"])
    p.add_argument("--batch-size", type=int, default=None, help="default: 64 on CUDA, 8 on a CPU")
    p.add_argument("--steps", type=int, default=5)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--threads", type=int, default=0)
    a = p.parse_args(argv)
    device = torch.device(a.device)
    if a.threads:
        torch.set_num_threads(a.threads)
    batch_size = a.batch_size or (64 if device.type == "cuda" else 8)

    with tempfile.TemporaryDirectory() as tmp:
        write_synthetic_dataset(tmp, episodes=2, seed=0)
        data = SequenceDataset(tmp, crop=(76, 76))
        cfg = preset(a.preset)
        cfg.model.cameras = tuple(data.camera_models)
        cfg.model.camera_models = tuple(data.camera_models.values())
        sample = data[0]
        cfg.model.robots = tuple(sample["obs"]["robots"])
        cfg.model.gripper_dims = tuple(v["gripper"].shape[-1] for v in sample["obs"]["robots"].values())
        batch = torch.utils.data.default_collate([data[i % len(data)] for i in range(batch_size)])
        raven = RavenModel(cfg)
        fit_normalizer(raven, data)
        diffpo_cfg = DiffPoConfig() if a.preset == "paper" else DiffPoConfig(down_dims=(64, 128, 256))
        baseline = DiffusionPolicyModel(cfg, diffpo_cfg)
        fit_diffpo_normalizer(baseline, data)

    batch = to_device(batch, device)
    rows = []
    for name, model in (("RAVEN", raven), ("DiffPo", baseline)):
        model.to(device).train()
        params = sum(p.numel() for p in model.parameters()) / 1e6
        t = statistics.median(time_steps(model, batch, a.steps, a.warmup, device))
        rows.append((name, params, t))
    print(f"device {device} ({torch.get_num_threads()} threads), preset {a.preset}, batch {batch_size}"
          + (" (reduced from the paper's 64 for a CPU)" if device.type == "cpu" and batch_size < 64 else ""))
    print(f"{'model':8} {'params (M)':>11} {'step (s)':>9}")
    for name, params, t in rows:
        print(f"{name:8} {params:11.1f} {t:9.3f}")
    print(f"ratio RAVEN / DiffPo per training step: {rows[0][2] / rows[1][2]:.2f} (paper: 0.85 for the whole pipeline)")


if __name__ == "__main__":
    main()
