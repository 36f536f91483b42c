"""Where a RAVEN training step spends its time, before and after the cpu-small changes, in one process.

    python benchmarks/raven_train_step.py                         # synthetic 84 x 84 two-camera data
    python benchmarks/raven_train_step.py --dataset data/lift     # a collected dataset
    python benchmarks/raven_train_step.py --threads 1 --batches 30

Configurations of the ``cpu-small`` preset run the same loop (DataLoader in the main process,
forward, backward, AdamW, EMA) on the same data, one change at a time:

``before``
    the preset as it was: two observation steps, one (noise, time) draw per sample, frames read
    from HDF5 for every sample, ResNet stage strides ``(1, 2, 2, 2)``;
``one step``
    ``model.n_obs_steps = 1`` (half the images through the backbone);
``+ k=4``
    ``flow.samples_per_observation = 4`` (the decoder runs on four draws per encoding);
``+ cache``
    frames cached in memory (``data.cache_frames``);
``+ strides``
    ``model.backbone_strides = (2, 2, 2, 1)`` (the first ResNet stage at a quarter of the pixels);
``+ batched crops``
    the DataLoader fetches a whole batch through ``SequenceDataset.__getitems__`` (one crop and one
    camera model per camera and batch); every row above fetches one sample at a time, as the
    sampler did before;
``k=8``
    the same with eight draws;
``after``
    the preset as it is now.

Each row splits the median step into data loading, encoder forward (backbone, tokenizers,
transformer), the rest of the forward (relative actions, decoder, loss), backward, optimizer + EMA;
the last column is the ratio of the whole step to ``before``. The timings depend on the machine and
on what else runs on it: compare the ratios, measured side by side.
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

from raven.config import apply_overrides, preset  # noqa: E402
from raven.policies import build_model, fit_statistics  # noqa: E402
from raven.training import EMA, build_datasets, describe_dataset  # noqa: E402

STRIDES = ["model.n_obs_steps=1", "flow.samples_per_observation=4", "data.cache_frames=true",
           "model.backbone_strides=2,2,2,1"]
CONFIGS = {
    "before": ["model.n_obs_steps=2", "flow.samples_per_observation=1", "data.cache_frames=false",
               "model.backbone_strides=1,2,2,2"],
    "one step": ["model.n_obs_steps=1", "flow.samples_per_observation=1", "data.cache_frames=false",
                 "model.backbone_strides=1,2,2,2"],
    "+ k=4": ["model.n_obs_steps=1", "flow.samples_per_observation=4", "data.cache_frames=false",
              "model.backbone_strides=1,2,2,2"],
    "+ cache": ["model.n_obs_steps=1", "flow.samples_per_observation=4", "data.cache_frames=true",
                "model.backbone_strides=1,2,2,2"],
    "+ strides": STRIDES,
    "+ batched crops": STRIDES,  # the same configuration, fetched a batch at a time
    "k=8": ["model.n_obs_steps=1", "flow.samples_per_observation=8", "data.cache_frames=true",
            "model.backbone_strides=2,2,2,1"],
    "after": [],
}
PER_SAMPLE_FETCH = ("before", "one step", "+ k=4", "+ cache", "+ strides")  # the sampler before batched crops
STAGES = ("load", "encode", "decode+loss", "backward", "optimizer+EMA")


class OneSampleAtATime(torch.utils.data.Dataset):
    """``dataset`` without its ``__getitems__``: the DataLoader fetches (and crops) one sample at a time."""

    def __init__(self, dataset: torch.utils.data.Dataset) -> None:
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, index: int) -> dict:
        return self.dataset[index]


def time_config(dataset: str, overrides: list[str], batches: int, warmup: int, batch_size: int,
                per_sample_fetch: bool = False) -> dict[str, float]:
    """Median seconds per stage of one training step."""
    cfg = preset("cpu-small")
    cfg.data.dataset = dataset
    cfg.data.val_fraction = 0.0
    apply_overrides(cfg, overrides)
    cfg.train.batch_size = batch_size
    train_set, _ = build_datasets(cfg)
    describe_dataset(cfg, train_set)
    torch.manual_seed(0)
    model = build_model(cfg).train()
    fit_statistics(model, train_set, max_samples=256, seed=0)
    optimizer = torch.optim.AdamW(model.parameters(), lr=cfg.train.lr)
    ema = EMA(model, cfg.train.ema_power, cfg.train.ema_max_decay)
    source = OneSampleAtATime(train_set) if per_sample_fetch else train_set
    loader = torch.utils.data.DataLoader(source, batch_size=batch_size, shuffle=True, drop_last=True,
                                         generator=torch.Generator().manual_seed(0))
    times: dict[str, list[float]] = {s: [] for s in STAGES}
    it = iter(loader)
    for k in range(warmup + batches):
        t0 = time.perf_counter()
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            batch = next(it)
        t1 = time.perf_counter()
        encode = model.encode
        spent = {}

        def timed_encode(obs, _encode=encode):
            start = time.perf_counter()
            out = _encode(obs)
            spent["encode"] = time.perf_counter() - start
            return out

        model.encode = timed_encode  # type: ignore[method-assign]
        loss = model.compute_loss(batch)["loss"]
        del model.encode
        t2 = time.perf_counter()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t3 = time.perf_counter()
        optimizer.step()
        ema.update(model)
        t4 = time.perf_counter()
        if k >= warmup:
            times["load"].append(t1 - t0)
            times["encode"].append(spent["encode"])
            times["decode+loss"].append(t2 - t1 - spent["encode"])
            times["backward"].append(t3 - t2)
            times["optimizer+EMA"].append(t4 - t3)
    return {s: statistics.median(v) for s, v in times.items()}


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", default=None, help="dataset directory (default: a synthetic one, 84 x 84, two cameras)")
    p.add_argument("--batches", type=int, default=20)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--batch-size", type=int, default=None, help="default: the preset's")
    p.add_argument("--threads", type=int, default=0)
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    batch_size = a.batch_size or preset("cpu-small").train.batch_size
    with tempfile.TemporaryDirectory() as tmp:
        dataset = a.dataset
        if dataset is None:
            from raven.synthetic import write_synthetic_dataset

            dataset = str(write_synthetic_dataset(Path(tmp) / "synthetic", episodes=6, seed=0, steps=40))
        results = {name: time_config(dataset, o, a.batches, a.warmup, batch_size, name in PER_SAMPLE_FETCH)
                   for name, o in CONFIGS.items()}
    total = {name: sum(r.values()) for name, r in results.items()}
    print(f"cpu-small training step, batch {batch_size}, {torch.get_num_threads()} threads, "
          f"{'synthetic data' if a.dataset is None else a.dataset} (median seconds of {a.batches} steps)")
    print(f"{'config':16}" + "".join(f"{s:>15}" for s in STAGES) + f"{'step':>9}{'ratio':>7}")
    for name, r in results.items():
        print(f"{name:16}" + "".join(f"{r[s]:15.3f}" for s in STAGES) + f"{total[name]:9.3f}{total[name] / total['before']:7.2f}")
    return results


if __name__ == "__main__":
    main()
