"""The training loop: AdamW, cosine schedule with warm-up, EMA, checkpoints, resume, DDP.

One function, :func:`train`, runs a whole job from a :class:`raven.config.Config`:

1. distributed set-up from ``torchrun``'s environment (``RANK``/``WORLD_SIZE``/``LOCAL_RANK``;
   gloo on CPU, NCCL on GPU), or a single process;
2. the datasets (train/validation split) and the normalization statistics;
3. model, AdamW, a linear warm-up followed by a cosine decay, an EMA of the weights;
4. resume from ``runs/<name>/checkpoints/latest.json`` if present: weights, optimizer, scheduler,
   EMA, RNG states, the step counter and the position in the epoch;
5. the loop, each rank reading its shard (:class:`~torch.utils.data.DistributedSampler`);
   rank 0 alone writes checkpoints, ``metrics.csv`` and ``loss.png``.
"""

from __future__ import annotations

import copy
import csv
import io
import math
import os
import random
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor, nn
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler

from raven.atomic import atomic_write_bytes
from raven.checkpoint import list_checkpoints, save_model, write_checkpoint_dir
from raven.config import Config
from raven.observation import Observation

__all__ = [
    "EMA",
    "DistInfo",
    "TrainingClock",
    "cosine_with_warmup",
    "move_to",
    "train",
    "METRIC_COLUMNS",
]

TRAIN_WEIGHTS_FILE = "train_weights.safetensors"
TRAINING_STATE_FILE = "training_state.pt"
METRIC_COLUMNS = (
    "step", "epoch", "lr", "loss", "loss_translation", "loss_rotation", "loss_gripper",
    "val_loss", "val_pos_error", "val_pos_error_hold", "seconds",
)  # fmt: skip


# ----------------------------------------------------------------------------------------------
# small pieces
# ----------------------------------------------------------------------------------------------
class EMA:
    """Exponential moving average of a model's weights (Diffusion Policy's ``EMAModel`` schedule).

    With the power schedule the decay of update ``n`` (0-based) is ``1 - (1 + n) ** -power`` clipped
    to ``[0, max_decay]``; a fixed ``decay > 0`` replaces the schedule. Floating-point parameters and
    buffers are averaged, other buffers copied.

    Args:
        model: the trained module (unwrapped, not the DDP wrapper).
        power: 0.75 in Diffusion Policy.
        max_decay: 0.9999 in Diffusion Policy.
        decay: fixed decay in (0, 1), or 0 for the power schedule.
    """

    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999, decay: float = 0.0) -> None:
        if not 0 <= decay < 1:
            raise ValueError(f"decay: expected a number in [0, 1), got {decay!r}")
        if not 0 < max_decay < 1:
            raise ValueError(f"max_decay: expected a number in (0, 1), got {max_decay!r}")
        self.averaged = copy.deepcopy(model).eval()
        self.averaged.requires_grad_(False)
        self.power, self.max_decay, self.fixed_decay = float(power), float(max_decay), float(decay)
        self.num_updates = 0

    def decay(self, n: int) -> float:
        """Decay used by update number ``n``."""
        if self.fixed_decay > 0:
            return self.fixed_decay
        return min(max(1.0 - (1.0 + n) ** -self.power, 0.0), self.max_decay)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        d = self.decay(self.num_updates)
        current = model.state_dict()
        for name, avg in self.averaged.state_dict().items():
            if avg.dtype.is_floating_point:
                avg.mul_(d).add_(current[name].detach(), alpha=1.0 - d)
            else:
                avg.copy_(current[name])
        self.num_updates += 1

    def state_dict(self) -> dict[str, Any]:
        return {"averaged": self.averaged.state_dict(), "num_updates": self.num_updates}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.averaged.load_state_dict(state["averaged"])
        self.num_updates = int(state["num_updates"])


class TrainingClock:
    """Seconds of training summed over the commands of a run, and the fraction of a time budget they spent.

    A resumed run goes on counting from the seconds its checkpoint recorded, so ``metrics.csv``'s ``seconds``
    column and the budget (``train.max_minutes``) cover the whole run, not the last command. In a DDP job the
    ranks agree on rank 0's reading (:meth:`tick` broadcasts it): they stop at the same step and decay the
    learning rate alike.

    Args:
        budget_seconds: the time budget (0: none; :attr:`fraction` stays 0).
        spent: seconds already trained (the resumed checkpoint's).
        now: the clock read (``time.monotonic``; tests pass a fake).
    """

    def __init__(self, budget_seconds: float = 0.0, spent: float = 0.0, now: Any = time.monotonic) -> None:
        self.budget_seconds = float(budget_seconds)
        self._now = now
        self._start: float | None = None
        self.resume(spent)

    def resume(self, spent: float) -> None:
        """Go on from ``spent`` seconds already trained (a resumed checkpoint's)."""
        self.spent = float(spent)
        self.fraction = 0.0 if self.budget_seconds <= 0 else min(1.0, self.spent / self.budget_seconds)

    def start(self) -> None:
        """Start counting (the seconds before are not training: set-up, datasets, statistics)."""
        self._start = self._now()

    def seconds(self) -> float:
        """Seconds trained so far, this command's and those before."""
        return self.spent + (0.0 if self._start is None else self._now() - self._start)

    def tick(self, distributed: bool = False) -> None:
        """Read the clock once per step: :attr:`fraction` of the budget spent (the same on every rank)."""
        if self.budget_seconds <= 0:
            return
        fraction = min(1.0, self.seconds() / self.budget_seconds)
        if distributed:
            agreed = torch.tensor([fraction], dtype=torch.float64)
            dist.broadcast(agreed, src=0)
            fraction = float(agreed.item())
        self.fraction = fraction

    @property
    def out_of_time(self) -> bool:
        """Whether the budget is spent (never without one)."""
        return self.budget_seconds > 0 and self.fraction >= 1.0


def cosine_with_warmup(optimizer: torch.optim.Optimizer, warmup_steps: int, total_steps: int,
                       clock: TrainingClock | None = None) -> torch.optim.lr_scheduler.LambdaLR:
    """Linear warm-up from 0 over ``warmup_steps``, then a cosine decay to 0 at ``total_steps``
    (Diffusion Policy's ``get_scheduler("cosine")``).

    With a ``clock`` that has a time budget, the decay's progress is the larger of the step fraction and the
    budget fraction the clock has spent, so the rate reaches 0 when the budget runs out, however fast the
    machine steps (the warm-up stays in steps).
    """

    def factor(step: int) -> float:
        if step < warmup_steps:
            return float(step + 1) / float(max(1, warmup_steps))
        progress = (step - warmup_steps) / float(max(1, total_steps - warmup_steps))
        if clock is not None:
            progress = max(progress, clock.fraction)
        return max(0.0, 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0))))

    return torch.optim.lr_scheduler.LambdaLR(optimizer, factor)


def move_to(batch: Any, device: torch.device, dtype: torch.dtype | None = None) -> Any:
    """Move a nested dict/list of tensors to ``device`` (floating tensors also to ``dtype``); typed values with a
    ``to(device, dtype)`` method (:class:`raven.observation.Observation`) move themselves."""
    if isinstance(batch, Tensor):
        if dtype is not None and batch.dtype.is_floating_point:
            return batch.to(device=device, dtype=dtype, non_blocking=True)
        return batch.to(device, non_blocking=True)
    if isinstance(batch, Observation):
        return batch.to(device, dtype)
    if isinstance(batch, Mapping):
        return {k: move_to(v, device, dtype) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(move_to(v, device, dtype) for v in batch)
    return batch


@dataclass
class DistInfo:
    """Where this process sits in a (possibly single-process) job."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def _setup_distributed(device_name: str) -> tuple[DistInfo, torch.device]:
    info = DistInfo(
        rank=int(os.environ.get("RANK", 0)),
        world_size=int(os.environ.get("WORLD_SIZE", 1)),
        local_rank=int(os.environ.get("LOCAL_RANK", 0)),
    )
    if device_name == "auto":
        device_name = "cuda" if torch.cuda.is_available() else "cpu"
    if device_name == "cuda" and info.distributed:
        device_name = f"cuda:{info.local_rank}"
    device = torch.device(device_name)
    if device.type == "cuda" and device.index is not None:
        torch.cuda.set_device(device)
    if info.distributed and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return info, device


class _ResumableSampler(Sampler[int]):
    """A :class:`DistributedSampler` (this rank's shard, reshuffled per epoch) that can skip the
    first ``skip`` indices of the current epoch, so a resumed run sees the same batches."""

    def __init__(self, dataset: Dataset, info: DistInfo, seed: int) -> None:
        self.inner = DistributedSampler(
            dataset, num_replicas=info.world_size, rank=info.rank, shuffle=True, seed=seed, drop_last=True
        )
        self.skip = 0

    def set_epoch(self, epoch: int, skip: int = 0) -> None:
        self.inner.set_epoch(epoch)
        self.skip = skip

    def __iter__(self) -> Iterator[int]:
        return iter(list(self.inner)[self.skip :])

    def __len__(self) -> int:
        return len(self.inner) - self.skip


def _rng_state() -> dict[str, Any]:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _seed_all(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


# ----------------------------------------------------------------------------------------------
# logging
# ----------------------------------------------------------------------------------------------
class MetricsLog:
    """``metrics.csv`` (appended, one row per logged step) and ``loss.png`` (rewritten atomically)."""

    def __init__(self, run_dir: Path, loss_name: str = "training loss") -> None:
        self.csv_path = run_dir / "metrics.csv"
        self.png_path = run_dir / "loss.png"
        self.loss_name = loss_name  # the loss axis's label (the policy's registered ``loss_name``)

    def truncate_after(self, step: int) -> None:
        """Drop rows logged after ``step`` (a resumed run repeats them); a file written with other
        columns (an older version) is rewritten with the current ones."""
        rows = self.rows()
        kept = [r for r in rows if int(float(r["step"])) <= step]
        if len(kept) != len(rows) or (rows and tuple(rows[0].keys()) != METRIC_COLUMNS):
            self._write(kept)

    def rows(self) -> list[dict[str, str]]:
        if not self.csv_path.is_file():
            return []
        with open(self.csv_path, newline="") as f:
            return list(csv.DictReader(f))

    def _write(self, rows: list[Mapping[str, Any]]) -> None:
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(METRIC_COLUMNS))
        writer.writeheader()
        for r in rows:
            writer.writerow({k: r.get(k, "") for k in METRIC_COLUMNS})
        atomic_write_bytes(self.csv_path, buf.getvalue().encode())

    def append(self, row: Mapping[str, Any]) -> None:
        new = not self.csv_path.is_file()
        with open(self.csv_path, "a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(METRIC_COLUMNS))
            if new:
                writer.writeheader()
            writer.writerow({k: _fmt(row.get(k, "")) for k in METRIC_COLUMNS})
            f.flush()

    def plot(self) -> None:
        import matplotlib

        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        rows = self.rows()
        if not rows:
            return

        def column(name: str) -> np.ndarray:
            return np.array([float(r[name]) if r.get(name) else np.nan for r in rows])

        steps, loss, val = column("step"), column("loss"), column("val_loss")
        err, hold = column("val_pos_error"), column("val_pos_error_hold")
        panels = 2 if np.isfinite(err).any() else 1
        fig, axes = plt.subplots(1, panels, figsize=(6 * panels, 4), dpi=100, squeeze=False)
        ax = axes[0, 0]
        ax.plot(steps, loss, label="train loss", lw=1)
        if np.isfinite(val).any():
            ok = np.isfinite(val)
            ax.plot(steps[ok], val[ok], "o-", label="validation loss", ms=3)
        ax.set_xlabel("step")
        ax.set_ylabel(self.loss_name)
        if np.nanmin(np.concatenate([loss, val])) > 0:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
        ax.legend()
        if panels == 2:
            ax = axes[0, 1]
            ok = np.isfinite(err)
            ax.plot(steps[ok], 100 * err[ok], "o-", ms=3, label="policy (sampled targets)")
            ax.plot(steps[ok], 100 * hold[ok], "--", label="holding the current pose")
            ax.set_xlabel("step")
            ax.set_ylabel("validation position error of executed steps (cm)")
            ax.set_ylim(bottom=0)
            ax.grid(alpha=0.3)
            ax.legend()
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        plt.close(fig)
        atomic_write_bytes(self.png_path, buf.getvalue())


def _fmt(v: Any) -> Any:
    return f"{v:.6g}" if isinstance(v, float) else v


# ----------------------------------------------------------------------------------------------
# data
# ----------------------------------------------------------------------------------------------
def _logged_seconds(run_dir: Path, step: int) -> float:
    """The ``seconds`` that ``metrics.csv`` logged at ``step`` (0 when not logged)."""
    for row in reversed(MetricsLog(run_dir).rows()):
        if row.get("step") and int(float(row["step"])) <= step and row.get("seconds"):
            return float(row["seconds"])
    return 0.0


def build_datasets(cfg: Config) -> tuple[Dataset, Dataset | None]:
    """Train and validation :class:`raven.data.SequenceDataset` (a seeded split of the episodes;
    random crops for training, centre crops for validation).

    The episodes are taken in :meth:`raven.data.EpisodeDataset.canonical_order` (by episode key), so
    ``data.max_episodes`` (the first N), the split and the sample order follow the demonstrations, not the order
    in which parallel collection workers wrote them.
    """
    from raven.data import EpisodeDataset, SequenceDataset

    kwargs: dict[str, Any] = dict(
        obs_steps=cfg.model.n_obs_steps,
        action_steps=cfg.model.horizon,
        crop=cfg.model.crop_size,
        resize=cfg.data.resize or None,
        cache_frames=cfg.data.cache_frames,
    )
    episodes = EpisodeDataset(cfg.data.dataset)
    order = episodes.canonical_order()  # by episode key: independent of the order parallel writers finished
    if cfg.data.max_episodes:
        order = order[: cfg.data.max_episodes]
    full = SequenceDataset(episodes, train=True, episodes=order, **kwargs)
    warn_small_crop(full.crop, full.frame_sizes)
    if cfg.data.val_fraction <= 0 or full.num_episodes < 2:
        return full, None
    return full.split(cfg.data.val_fraction, seed=cfg.train.seed)


#: a square crop whose side is below this fraction of a frame's shorter side draws a warning (the presets crop 76 of 84)
SMALL_CROP_FRACTION = 0.75


def warn_small_crop(crop: tuple[int, int] | None, frame_sizes: Mapping[str, tuple[int, int]]) -> None:
    """Warn when ``model.crop_size`` keeps much less of the frames than the presets do (76 of 84: 0.9 of the side).

    A crop of 76 on 128 x 128 frames trains and evaluates consistently (the intrinsics follow the crop) but sees a
    third of the scene: almost always a preset's crop left at its 84 x 84 value. ``crop``: the dataset's resolved
    ``(H, W)`` crop (:attr:`raven.data.SequenceDataset.crop`, ``None`` for none); ``frame_sizes``: camera name to the
    ``(H, W)`` it is cut from, after ``data.resize`` (:attr:`raven.data.SequenceDataset.frame_sizes`).
    """
    import warnings

    if crop is None:
        return
    ch, cw = crop
    shown = ch if ch == cw else f"{ch},{cw}"
    for name, (h, w) in frame_sizes.items():
        if ch < SMALL_CROP_FRACTION * h or cw < SMALL_CROP_FRACTION * w:
            suggested = int(round(0.9 * min(h, w)))
            warnings.warn(
                f"model.crop_size={shown} keeps {ch / h:.0%} x {cw / w:.0%} of camera {name!r}'s {h} x {w} "
                f"frames (the presets: 76 of 84); for {h} x {w} frames set model.crop_size={suggested}",
                stacklevel=2,
            )
            return


def describe_dataset(cfg: Config, dataset: Any) -> None:
    """Fill ``cfg.model``'s data description (camera names/models, robots, gripper sizes)."""
    cameras = tuple(dataset.camera_names)
    models = dataset.camera_models
    robots = tuple(dataset.robot_names)
    grippers = dataset.gripper_dims
    cfg.model.cameras = cameras
    cfg.model.camera_models = tuple(models[c] for c in cameras)
    cfg.model.robots = robots
    cfg.model.gripper_dims = tuple(int(grippers[r]) for r in robots)


# ----------------------------------------------------------------------------------------------
# the loop
# ----------------------------------------------------------------------------------------------
def _evaluate(model: nn.Module, loader: DataLoader, device: torch.device, batches: int, seed: int) -> dict[str, float]:
    """Validation metrics over ``batches`` batches, with fixed flow noise and times (comparable across steps).

    Returns:
        ``val_loss``: the flow-matching loss; ``val_pos_error``: mean distance (metres) between the
        sampled targets of the executed steps (the first ``n_action_steps``) and the demonstrated ones,
        over arms and samples; ``val_pos_error_hold``: the same for "stay where you are" (the current
        end-effector position), the reference a policy that ignores the observation cannot beat by much.
    """
    gen = torch.Generator(device=device).manual_seed(seed)
    totals = {"val_loss": 0.0, "val_pos_error": 0.0, "val_pos_error_hold": 0.0}
    n = 0
    was_training = model.training
    model.eval()
    n_exec = int(model.config.model.n_action_steps) if hasattr(model, "config") else None
    with torch.no_grad():
        for i, batch in enumerate(loader):
            if i >= batches:
                break
            batch = move_to(batch, device)
            totals["val_loss"] += float(model.compute_loss(batch, generator=gen)["loss"])
            predicted = model.predict_absolute(batch["obs"], generator=gen)
            err, hold = 0.0, 0.0
            for arm, fields in predicted.items():
                target = batch["action"][arm]["target_pos"][:, :n_exec].to(fields["target_pos"].dtype)
                current = batch["obs"]["robots"][arm]["eef_pos"][:, -1:].to(target.dtype)
                err += float((fields["target_pos"][:, :n_exec] - target).norm(dim=-1).mean())
                hold += float((current - target).norm(dim=-1).mean())
            totals["val_pos_error"] += err / max(1, len(predicted))
            totals["val_pos_error_hold"] += hold / max(1, len(predicted))
            n += 1
    model.train(was_training)
    return {k: v / max(1, n) for k, v in totals.items()}


def train(cfg: Config, *, train_set: Dataset | None = None, val_set: Dataset | None = None, run_mode: str = "auto") -> Path:
    """Run (or resume) a training job; returns the run directory ``runs/<name>``.

    Args:
        cfg: the configuration (``cfg.data.dataset`` is read unless datasets are given).
        train_set, val_set: datasets to use instead of ``cfg.data.dataset`` (tests).
        run_mode: ``"auto"`` (resume an unchanged run, refuse a changed dataset or config), ``"resume"``
            (resume even so) or ``"new"`` (a new run directory beside an existing one): :mod:`raven.run_identity`.
    """
    from raven.policies import build_model, fit_statistics, get_policy
    from raven.run_identity import check_train_config, dataset_fingerprint, decide_run, load_newest_intact
    from raven.run_identity import mark_finished, write_run_record
    from raven.train_guard import NonFiniteGuard

    tc = cfg.train
    check_train_config(tc)
    info, device = _setup_distributed(tc.device)
    if tc.threads > 0:
        torch.set_num_threads(tc.threads)
    elif info.distributed and device.type == "cpu":
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // info.world_size))
    _seed_all(tc.seed + info.rank)

    if train_set is None:
        train_set, val_set = build_datasets(cfg)
    describe_dataset(cfg, train_set)
    run_dir = Path(tc.runs_dir) / (tc.run_name or f"{cfg.preset}-{Path(cfg.data.dataset).name or 'run'}")
    ckpt_root = run_dir / "checkpoints"
    if not tc.resume and list_checkpoints(ckpt_root):
        raise ValueError(
            f"train.resume: false, but {run_dir} already holds checkpoints; give another train.run_name "
            f"(or delete that directory) to start over"
        )
    ckpts = list_checkpoints(ckpt_root) if tc.resume else []
    ds_root = getattr(getattr(train_set, "episodes_dataset", None), "root", None)
    fingerprint = dataset_fingerprint(ds_root)
    decision = decide_run(run_dir, cfg.to_dict(), fingerprint, steps=tc.steps, mode=run_mode,
                          checkpoint_step=int(ckpts[-1].name.split("_")[1]) if ckpts else None,
                          max_minutes=tc.max_minutes)
    if info.is_main:
        print(decision.message)
    if decision.action == "finished":
        return run_dir
    if decision.run_dir != run_dir:  # --new-run beside an existing run
        run_dir, ckpts = decision.run_dir, []
        ckpt_root = run_dir / "checkpoints"
    resume_from = ckpts[-1] if ckpts else None

    model = build_model(cfg).to(device)
    if resume_from is None:
        fit_statistics(model, train_set, max_samples=cfg.data.stats_samples, seed=tc.seed)
    optimizer = torch.optim.AdamW(model.parameters(), lr=tc.lr, betas=tuple(tc.betas), weight_decay=tc.weight_decay)
    clock = TrainingClock(60.0 * tc.max_minutes)
    scheduler = cosine_with_warmup(optimizer, tc.warmup_steps, tc.steps, clock)
    ema = EMA(model, tc.ema_power, tc.ema_max_decay, tc.ema_decay) if tc.ema else None

    step, epoch, epoch_pos = 0, 0, 0
    if resume_from is not None:
        from safetensors.torch import load_file

        resume_from, (weights, state) = load_newest_intact(ckpts, lambda c: (
            load_file(str(c / TRAIN_WEIGHTS_FILE), device=str(device)),
            torch.load(c / TRAINING_STATE_FILE, map_location=device, weights_only=False)))
        model.load_state_dict(weights)
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        if ema is not None and state.get("ema") is not None:
            ema.load_state_dict(state["ema"])
        step, epoch, epoch_pos = int(state["step"]), int(state["epoch"]), int(state["epoch_pos"])
        # checkpoints written before the clock was saved: the seconds metrics.csv logged at that step
        clock.resume(state["train_seconds"] if "train_seconds" in state else _logged_seconds(run_dir, step))
        if info.is_main:
            _set_rng_state(state["rng"])
        else:
            _seed_all(tc.seed + 7919 * info.rank + step)

    sampler = _ResumableSampler(train_set, info, tc.seed)
    per_rank_batch = max(1, tc.batch_size // info.world_size)
    if len(sampler.inner) < per_rank_batch:
        raise ValueError(
            f"train.batch_size: {tc.batch_size} needs at least {per_rank_batch} samples per rank, "
            f"the training split has {len(train_set)}"
        )
    loader_kwargs = dict(batch_size=per_rank_batch, num_workers=cfg.data.num_workers, drop_last=True,
                         pin_memory=device.type == "cuda", persistent_workers=False)
    val_loader = None
    if val_set is not None and info.is_main:
        val_loader = DataLoader(val_set, batch_size=per_rank_batch, shuffle=False, num_workers=cfg.data.num_workers)

    net: nn.Module = model
    if info.distributed:
        net = nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)

    log = MetricsLog(run_dir, get_policy(cfg.policy).loss_name) if info.is_main else None
    if info.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        for stale in ckpt_root.glob(".step_*") if ckpt_root.is_dir() else []:  # left by a killed run
            shutil.rmtree(stale, ignore_errors=True)
        for stale in ckpt_root.glob(".*.tmp") if ckpt_root.is_dir() else []:  # a killed atomic write (latest.json)
            stale.unlink(missing_ok=True)
        atomic_write_bytes(run_dir / "config.json", cfg.to_json().encode())
        write_run_record(run_dir, cfg.to_dict(), fingerprint, step=step, status="running")
        if log is not None:
            log.truncate_after(step)

    guard = NonFiniteGuard(device, {i: p.name for i, p in enumerate(getattr(train_set, "episodes_dataset", None).episode_files)}
                           if hasattr(train_set, "episodes_dataset") else None)

    def save(at_step: int) -> None:
        guard.check()  # never a checkpoint of a model trained on a non-finite loss
        if not info.is_main:
            return
        deploy = ema.averaged if ema is not None else model
        training_state = {
            "step": at_step, "epoch": epoch, "epoch_pos": epoch_pos, "world_size": info.world_size,
            "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
            "ema": ema.state_dict() if ema is not None else None, "rng": _rng_state(),
            "train_seconds": clock.seconds(),
        }

        def write(tmp: Path) -> None:
            save_model(tmp, deploy.state_dict(), cfg)
            from safetensors.torch import save_file

            save_file({k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}, str(tmp / TRAIN_WEIGHTS_FILE))
            torch.save(training_state, tmp / TRAINING_STATE_FILE)

        write_checkpoint_dir(ckpt_root, at_step, write, keep=tc.keep_checkpoints)

    progress = None
    if info.is_main and tc.progress:
        from tqdm.auto import tqdm

        progress = tqdm(total=tc.steps, initial=step, desc=f"train {run_dir.name}", dynamic_ncols=True)

    clock.start()
    if step == 0 and val_loader is not None and log is not None:  # the untrained model's loss, for reference
        log.append({"step": 0, "epoch": 0, "lr": scheduler.get_last_lr()[0], "seconds": 0.0,
                    **_evaluate(ema.averaged if ema is not None else model, val_loader, device, tc.val_batches, tc.seed)})
    model.train()
    running: dict[str, Any] = {}
    running_n = 0
    while step < tc.steps and not clock.out_of_time:
        sampler.set_epoch(epoch, skip=epoch_pos * per_rank_batch)
        # its own generator: creating the iterator must not draw from the global RNG (exact resumes)
        loader_gen = torch.Generator().manual_seed(tc.seed + 1000 * epoch + info.rank)
        loader = DataLoader(train_set, sampler=sampler, generator=loader_gen, **loader_kwargs)
        for batch in loader:
            # checked and typed once, on the host: the forward pass then reads no tensor value back
            prepare = getattr(model, "prepare_batch", None)
            batch = prepare(batch) if prepare is not None else batch
            losses = net(move_to(batch, device))
            guard.update(losses["loss"], step + 1, batch)
            optimizer.zero_grad(set_to_none=True)
            losses["loss"].backward()
            if tc.grad_clip > 0:
                nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            optimizer.step()
            clock.tick(info.distributed)  # before the scheduler: the next rate follows the budget spent
            scheduler.step()
            if ema is not None:
                ema.update(model)
            step += 1
            epoch_pos += 1
            last = step >= tc.steps or clock.out_of_time
            for k, v in losses.items():  # summed on the device: no host sync per step
                running[k] = running.get(k, 0.0) + v.detach()
            running_n += 1
            if progress is not None:
                progress.update(1)
                if step % tc.log_every == 0 or last:
                    shown = {"loss": f"{float(losses['loss'].detach()):.4f}", "lr": f"{scheduler.get_last_lr()[0]:.2e}"}
                    if tc.max_minutes > 0:  # the bar counts steps; the budget is what ends the run
                        shown["min"] = f"{clock.seconds() / 60:.1f}/{tc.max_minutes:g}"
                    progress.set_postfix(shown)
            val_metrics = None
            if val_loader is not None and (step % tc.val_every == 0 or last):
                val_metrics = _evaluate(ema.averaged if ema is not None else model, val_loader, device, tc.val_batches, tc.seed)
            if log is not None and (step % tc.log_every == 0 or val_metrics is not None or last):
                row = {k: float(v) / running_n for k, v in running.items()}
                row.update(step=step, epoch=epoch, lr=scheduler.get_last_lr()[0], seconds=clock.seconds())
                if val_metrics is not None:
                    row.update(val_metrics)
                log.append(row)
                running, running_n = {}, 0
            if step % tc.checkpoint_every == 0 or last:
                save(step)
                if log is not None:
                    log.plot()
            if last:
                break
        else:
            epoch += 1
            epoch_pos = 0
            continue
        break
    if progress is not None:
        progress.close()
    if info.is_main:
        if clock.out_of_time and step < tc.steps:
            print(f"{run_dir.name}: train.max_minutes = {tc.max_minutes:g} spent at step {step} of {tc.steps}")
        mark_finished(run_dir, step, train_seconds=clock.seconds(), stopped="time" if step < tc.steps else "steps")
    if info.distributed:
        dist.barrier()
        dist.destroy_process_group()
    return run_dir
