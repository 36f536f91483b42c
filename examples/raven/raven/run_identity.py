"""What a run directory was made from, and whether a new ``train.py`` command may resume it.

A run directory ``runs/<name>/`` holds ``run.json``: a fingerprint of its dataset (each episode's key, step
count and file size, independent of how the files are numbered: :func:`dataset_fingerprint`), a hash of
the config fields that define the run, the run's status (``running`` / ``finished``) and its step count.
When ``train.py`` meets an existing run directory, :func:`decide_run` compares:

- nothing there, or no checkpoint yet: a new run (said on one line);
- same dataset and config, not finished: resume from the newest checkpoint (said on one line);
- same dataset and config, finished: nothing to train; says so (raise ``train.steps`` to go on, or
  ``train.max_minutes`` for a run that stopped when its time budget was spent);
- a changed dataset or config: refused with :class:`~raven.errors.RunMismatchError` naming what
  changed, unless the command asks ``--resume`` (resume anyway, said on one line) or ``--new-run`` (a new
  run directory ``<name>-2``, ``<name>-3``, ... beside the old one, which is never touched).

Fields that may change between the commands of one run (the step budget, logging, devices, workers)
are left out of the config hash: :data:`VOLATILE_FIELDS`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from raven.atomic import atomic_write_text
from raven.errors import RunMismatchError, UserError

__all__ = [
    "RUN_FILE",
    "RUN_MODES",
    "DIGEST_SCHEME",
    "VOLATILE_FIELDS",
    "RunDecision",
    "check_train_config",
    "dataset_fingerprint",
    "config_fingerprint",
    "decide_run",
    "write_run_record",
    "mark_finished",
    "read_run_record",
]

RUN_FILE = "run.json"
#: ``auto``: resume an unchanged run, refuse a changed one; ``resume``: resume even if changed; ``new``: a new directory
RUN_MODES = ("auto", "resume", "new")
#: how :func:`dataset_fingerprint`'s ``digest`` is made (records without a ``scheme`` hold the older listing digest)
DIGEST_SCHEME = "episode-keys-v2"
#: config fields that do not define a run (changing them and re-running resumes it)
VOLATILE_FIELDS = {
    "train": {"steps", "max_minutes", "resume", "progress", "device", "threads", "runs_dir", "run_name", "log_every", "val_every",
              "val_batches", "checkpoint_every", "keep_checkpoints"},
    "data": {"dataset", "num_workers"},
}


def check_train_config(train: Any) -> None:
    """Refuse step counts and sizes that would silently do nothing or divide by zero.

    Raises:
        UserError: naming the field, e.g. ``train.steps: expected a positive integer, got 0``.
    """
    for name in ("steps", "batch_size", "checkpoint_every", "log_every", "val_every"):
        value = getattr(train, name, None)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise UserError(f"train.{name}: expected a positive integer, got {value!r}")
    for name in ("val_batches", "warmup_steps", "keep_checkpoints"):
        value = getattr(train, name, None)
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
            raise UserError(f"train.{name}: expected an integer >= 0, got {value!r}")
    minutes = getattr(train, "max_minutes", 0.0)
    if isinstance(minutes, bool) or not isinstance(minutes, (int, float)) or not math.isfinite(minutes) or minutes < 0:
        raise UserError(f"train.max_minutes: expected a finite number of minutes >= 0 (0: no time budget), got {minutes!r}")


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def dataset_fingerprint(root: str | os.PathLike | None) -> dict[str, Any] | None:
    """``{"path", "episodes", "scheme", "digest", "listing_digest"}`` of a dataset directory, ``None`` for no path.

    ``digest`` (``scheme`` :data:`DIGEST_SCHEME`) identifies what the dataset holds, not how its files are
    numbered: one entry per episode of ``meta.json``'s index, keyed by its ``episode_key`` (``"seed:12"``,
    falling back to the file name for an episode without one), with its step count and file size, sorted by
    key; plus the name and size of every episode file the index does not list. The same demonstrations
    collected again with another number of workers (so finished, and numbered, in another order) give the
    same digest; another episode, a changed one or a missing one gives another.

    ``listing_digest`` is the digest of the records written before the keyed scheme (file names and sizes in
    file order, and the index): :func:`decide_run` compares it with a record that has no ``scheme``. The path
    is recorded but not compared (a dataset moved elsewhere is the same dataset, another one with the same
    folder name is not).
    """
    if root is None:
        return None
    root = Path(root)
    files = sorted((root / "episodes").glob("episode_*.h5")) if (root / "episodes").is_dir() else []
    listing = [(f.name, f.stat().st_size) for f in files]
    try:
        meta = json.loads((root / "meta.json").read_text(encoding="utf-8"))
        entries = [e for e in meta.get("episodes", []) if isinstance(e, Mapping)]
    except (OSError, ValueError):
        entries = None
    index = None if entries is None else [(e.get("file"), e.get("num_steps")) for e in entries]
    sizes = {f"episodes/{name}": size for name, size in listing}
    indexed = {e.get("file") for e in entries or []}
    keyed = sorted(((str(e.get("key") or e.get("file")), e.get("num_steps"), sizes.get(str(e.get("file"))))
                    for e in entries or []), key=lambda entry: entry[0])
    unindexed = [(name, size) for name, size in listing if f"episodes/{name}" not in indexed]
    return {"path": str(root.resolve()), "episodes": len(listing), "scheme": DIGEST_SCHEME,
            "digest": _digest([DIGEST_SCHEME, keyed, unindexed]), "listing_digest": _digest([listing, index])}


def config_fingerprint(config_dict: Mapping[str, Any]) -> str:
    """A hash of the config without :data:`VOLATILE_FIELDS` (and without the data description that
    training fills in from the dataset, which the dataset fingerprint covers)."""
    d = json.loads(json.dumps(config_dict, default=str))
    for section, names in VOLATILE_FIELDS.items():
        for name in names:
            d.get(section, {}).pop(name, None)
    for name in ("cameras", "camera_models", "robots", "gripper_dims"):
        d.get("model", {}).pop(name, None)
    return _digest(d)


def _same_dataset(recorded: Mapping[str, Any], current: Mapping[str, Any]) -> bool:
    """Whether a run record's dataset fingerprint and the current one describe the same dataset: by the keyed
    digest where the record has it, by the older listing digest for a record written before it."""
    if recorded.get("scheme") == current.get("scheme"):
        return recorded.get("digest") == current.get("digest")
    if recorded.get("scheme") is None:
        return recorded.get("digest") == current.get("listing_digest")
    return False  # a scheme this version does not know: not assumed equal


def _changed_fields(old: Mapping[str, Any], new: Mapping[str, Any]) -> list[str]:
    out = []
    new = json.loads(json.dumps(new, default=str))  # tuples as lists, like the record
    for section in sorted(set(old) | set(new)):
        a, b = old.get(section), new.get(section)
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            for k in sorted(set(a) | set(b)):
                if k in VOLATILE_FIELDS.get(section, set()) or (section == "model" and k in
                                                               ("cameras", "camera_models", "robots", "gripper_dims")):
                    continue
                if a.get(k) != b.get(k):
                    out.append(f"{section}.{k}: {a.get(k)!r} -> {b.get(k)!r}")
        elif a != b:
            out.append(f"{section}: {a!r} -> {b!r}")
    return out


@dataclass
class RunDecision:
    """What :func:`decide_run` decided.

    Attributes:
        run_dir: the run directory to use (another one with ``mode="new"``).
        action: ``"new"``, ``"resume"`` or ``"finished"``.
        message: the one line to print.
    """

    run_dir: Path
    action: str
    message: str


def read_run_record(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """``run_dir/run.json`` (``None`` when there is none).

    Raises:
        UserError: the file is there but unreadable.
    """
    run_dir = Path(run_dir)
    try:
        return json.loads((run_dir / RUN_FILE).read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as exc:
        raise UserError(f"{run_dir / RUN_FILE}: unreadable ({exc}); delete it to accept the run as it is") from None


def decide_run(run_dir: str | os.PathLike, config_dict: Mapping[str, Any], dataset: Mapping[str, Any] | None,
               *, steps: int, checkpoint_step: int | None, mode: str = "auto", max_minutes: float = 0.0) -> RunDecision:
    """Decide whether a training command starts, resumes or finds finished the run at ``run_dir``.

    Args:
        run_dir: ``runs/<name>``.
        config_dict: the new command's ``Config.to_dict()``.
        dataset: :func:`dataset_fingerprint` of the new command's dataset (``None``: not compared).
        steps: the new command's ``train.steps``.
        checkpoint_step: the step of the newest checkpoint in the run directory (``None``: none).
        mode: one of :data:`RUN_MODES`.
        max_minutes: the new command's ``train.max_minutes``: a run that finished because its time budget was
            spent is finished while the budget is not raised.

    Raises:
        RunMismatchError: the dataset or config changed and ``mode`` is ``"auto"``.
    """
    if mode not in RUN_MODES:
        raise UserError(f"mode: expected one of {RUN_MODES}, got {mode!r}")
    run_dir = Path(run_dir)
    record = read_run_record(run_dir)
    if mode == "new" and (checkpoint_step is not None or record is not None):
        k = 2
        while (run_dir.parent / f"{run_dir.name}-{k}").exists():
            k += 1
        fresh = run_dir.parent / f"{run_dir.name}-{k}"
        return RunDecision(fresh, "new", f"new run {fresh} (--new-run; {run_dir} is left as it is)")
    if checkpoint_step is None:
        return RunDecision(run_dir, "new", f"new run {run_dir}")
    problems = []
    if record is None:  # made before run.json existed: nothing to compare, resumed as before (and recorded now)
        return RunDecision(run_dir, "resume", f"resuming {run_dir} from step {checkpoint_step} of {steps} "
                           f"(no {RUN_FILE}: its dataset and config were not recorded, they are from now on)")
    else:
        old_ds = record.get("dataset")
        if dataset is not None and old_ds is not None and not _same_dataset(old_ds, dataset):
            problems.append(f"the dataset changed: the run was trained on {old_ds.get('path')} ({old_ds.get('episodes')} "
                            f"episode files), this command gives {dataset.get('path')} ({dataset.get('episodes')})")
        if record.get("config_digest") != config_fingerprint(config_dict):
            changed = _changed_fields(record.get("config", {}), config_dict)
            problems.append("the config changed: " + ("; ".join(changed[:6]) if changed else "(fields differ)"))
    done = int(checkpoint_step)
    if problems and mode == "auto":
        raise RunMismatchError(
            f"run {run_dir}: " + "; ".join(problems) + ". Pass --resume to resume it anyway, --new-run to start a new "
            "run beside it, or another train.run_name"
        )
    prefix = f"resuming {run_dir} anyway (--resume; " + "; ".join(problems) + ")" if problems else f"resuming {run_dir}"
    if done >= steps:
        return RunDecision(run_dir, "finished", f"run {run_dir} is finished ({done} of {steps} steps): nothing to "
                           "train; raise train.steps to train on, or pass --new-run for a new run")
    spent = record.get("train_seconds") if record is not None and record.get("status") == "finished" else None
    if max_minutes > 0 and spent is not None and done == record.get("step") and spent >= 60.0 * max_minutes:
        return RunDecision(run_dir, "finished", f"run {run_dir} is finished (its time budget, train.max_minutes = "
                           f"{max_minutes:g}, was spent at step {done}): nothing to train; raise train.max_minutes "
                           "to train on, or pass --new-run for a new run")
    return RunDecision(run_dir, "resume", f"{prefix} from step {done} of {steps}")


def write_run_record(run_dir: str | os.PathLike, config_dict: Mapping[str, Any], dataset: Mapping[str, Any] | None,
                     *, step: int, status: str) -> None:
    """Write ``run_dir/run.json`` atomically (``status``: ``"running"`` or ``"finished"``)."""
    run_dir = Path(run_dir)
    record = {"dataset": dataset, "config_digest": config_fingerprint(config_dict),
              "config": json.loads(json.dumps(config_dict, default=str)), "step": int(step), "status": status}
    atomic_write_text(run_dir / RUN_FILE, json.dumps(record, indent=2) + "\n")


def mark_finished(run_dir: str | os.PathLike, step: int, *, train_seconds: float | None = None,
                  stopped: str = "steps") -> None:
    """Set ``status: finished``, the final step, the seconds trained and why it stopped (``"steps"``: at
    ``train.steps``; ``"time"``: its ``train.max_minutes`` were spent) in ``run.json``."""
    run_dir = Path(run_dir)
    record = read_run_record(run_dir) or {}
    record.update(status="finished", step=int(step), stopped=stopped)
    if train_seconds is not None:
        record["train_seconds"] = round(float(train_seconds), 3)
    atomic_write_text(run_dir / RUN_FILE, json.dumps(record, indent=2) + "\n")


def load_newest_intact(checkpoints: list[Path], load: Any) -> tuple[Path, Any]:
    """``(checkpoint, load(checkpoint))`` for the newest checkpoint that loads, trying older ones in turn.

    A damaged checkpoint (a truncated ``model.safetensors``, ``train_weights.safetensors`` or
    ``training_state.pt``) is named on one line and skipped; it is not deleted.

    Args:
        checkpoints: checkpoint directories, oldest first (:func:`raven.checkpoint.list_checkpoints`).
        load: ``load(directory)`` -> anything; raises on a damaged file.

    Raises:
        UserError: every checkpoint is damaged (each one named).
    """
    failures = []
    for ckpt in reversed(checkpoints):
        try:
            return ckpt, load(ckpt)
        except Exception as exc:  # safetensors, pickle, zip and OS errors all mean "damaged"
            failures.append(f"{ckpt.name}: {type(exc).__name__}: {exc}")
            print(f"checkpoint {ckpt} is damaged ({type(exc).__name__}: {exc}); trying the previous one")
    raise UserError(f"no intact checkpoint to resume from: {'; '.join(failures)}; pass --new-run to start over")
