"""Checkpoints: weights in safetensors, the config as JSON, all written atomically.

A checkpoint is a directory ``runs/<name>/checkpoints/step_XXXXXXXX/`` holding

- ``model.safetensors``: the weights to deploy (the EMA weights when EMA is on), including the
  normalization statistics (they are buffers of :class:`raven.normalize.Normalizer`);
- ``config.json``: the full :class:`raven.config.Config` (architecture and data description);
- ``train_weights.safetensors`` and ``training_state.pt``: what resuming needs (raw weights,
  optimizer, scheduler, EMA, RNG states, step); written by :mod:`raven.training`.

The directory is assembled under a temporary name and renamed into place, then
``checkpoints/latest.json`` is replaced atomically: a crash leaves the previous checkpoint intact
and never a half-written one under a final name. No pickles are needed to deploy a policy.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Callable, Mapping, Sequence

import torch
from torch import Tensor

from raven.atomic import atomic_write_bytes
from raven.atomic import fsync_dir as _fsync_dir
from raven.config import Config, apply_overrides, parse_overrides
from raven.errors import UserError

__all__ = [
    "MODEL_FILE",
    "CONFIG_FILE",
    "write_checkpoint_dir",
    "latest_checkpoint",
    "list_checkpoints",
    "save_model",
    "load_model",
    "load_policy",
    "checkpoint_policy",
    "check_checkpoint_policy",
]

MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
LATEST_FILE = "latest.json"


def _state_to_cpu(state: Mapping[str, Tensor]) -> dict[str, Tensor]:
    return {k: v.detach().to("cpu").contiguous() for k, v in state.items()}


def _safetensors_bytes(state: Mapping[str, Tensor], metadata: dict[str, str] | None = None) -> bytes:
    from safetensors.torch import save

    return save(_state_to_cpu(state), metadata=metadata)


def write_checkpoint_dir(root: str | os.PathLike, step: int, write: Callable[[Path], None], keep: int = 0) -> Path:
    """Create ``root/step_XXXXXXXX`` atomically.

    ``write(tmp_dir)`` fills a temporary directory (fsync its files); it is then renamed into place and
    ``root/latest.json`` updated. With ``keep > 0`` only the newest ``keep`` checkpoints are kept.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step_{int(step):08d}"
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=root))
    try:
        write(tmp)
        for p in tmp.iterdir():
            with open(p, "rb") as f:
                os.fsync(f.fileno())
        _fsync_dir(tmp)
        if final.exists():  # re-saving the same step: move the old one out of the way first
            trash = Path(tempfile.mkdtemp(prefix=f".old_{final.name}.", dir=root))
            os.replace(final, trash / final.name)
            os.replace(tmp, final)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            os.replace(tmp, final)
        _fsync_dir(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    atomic_write_bytes(root / LATEST_FILE, json.dumps({"step": int(step), "path": final.name}).encode())
    if keep > 0:
        for old in list_checkpoints(root)[:-keep]:
            shutil.rmtree(old, ignore_errors=True)
    return final


def list_checkpoints(root: str | os.PathLike) -> list[Path]:
    """Complete checkpoint directories under ``root``, oldest first."""
    root = Path(root)
    if not root.is_dir():
        return []
    found = [p for p in root.glob("step_*") if p.is_dir() and (p / MODEL_FILE).is_file() and (p / CONFIG_FILE).is_file()]
    return sorted(found, key=lambda p: int(p.name.split("_")[1]))


def latest_checkpoint(path: str | os.PathLike) -> Path | None:
    """The newest checkpoint under a run directory, a ``checkpoints`` directory, or ``path`` itself."""
    path = Path(path)
    if (path / MODEL_FILE).is_file():
        return path
    root = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    latest = root / LATEST_FILE
    if latest.is_file():
        try:
            candidate = root / json.loads(latest.read_text())["path"]
            if (candidate / MODEL_FILE).is_file():
                return candidate
        except (ValueError, KeyError):
            pass
    found = list_checkpoints(root)
    return found[-1] if found else None


def save_model(directory: str | os.PathLike, state_dict: Mapping[str, Tensor], config: Config) -> None:
    """Write ``model.safetensors`` and ``config.json`` into ``directory`` (each atomically)."""
    directory = Path(directory)
    metadata = {"format": "raven", "policy": str(config.policy)}
    atomic_write_bytes(directory / MODEL_FILE, _safetensors_bytes(state_dict, metadata))
    atomic_write_bytes(directory / CONFIG_FILE, config.to_json().encode())


#: shared config fields that may differ at inference from training (the weights do not depend on them): the
#: flow's sampling, the executed steps and the blending of overlapping chunks; a policy adds its own
#: (``inference_fields`` of its registration)
INFERENCE_OVERRIDES = (
    "flow.num_steps", "flow.schedule", "flow.exp_scale", "flow.sample_noise_scale", "model.n_action_steps",
    "model.chunk_blending", "model.ensemble_decay",
)  # fmt: skip


def load_model(
    path: str | os.PathLike,
    *,
    device: str | torch.device = "cpu",
    dtype: torch.dtype | None = None,
    overrides: Sequence[str] = (),
):
    """Rebuild the network of a checkpoint (or run) directory: the registered policy named by the config's
    ``policy`` (:mod:`raven.policies`; a config without one, written before there was a choice, is RAVEN's).

    Args:
        overrides: ``"section.field=value"`` changes of inference settings (sampling steps, start
            noise, executed steps: :data:`INFERENCE_OVERRIDES`, and the policy's own ``inference_fields``, such as
            ACT's temporal ensembling); others are refused by name.

    Returns:
        ``(model, config)``, the model in eval mode on ``device``.
    """
    from safetensors.torch import load_file

    from raven.policies import build_model, get_policy

    ckpt = latest_checkpoint(path)
    if ckpt is None:
        raise ValueError(f"path: no checkpoint ({MODEL_FILE} + {CONFIG_FILE}) under {os.fspath(path)!r}")
    try:
        config = Config.from_json((ckpt / CONFIG_FILE).read_text(encoding="utf-8"))
    except (ValueError, TypeError, KeyError) as exc:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise UserError(f"{ckpt / CONFIG_FILE}: damaged or not a RAVEN config ({type(exc).__name__}: {exc})") from None
    if overrides:
        pairs = parse_overrides(list(overrides))
        spec = get_policy(config.policy)
        allowed = (*INFERENCE_OVERRIDES, *(f"{spec.section}.{f}" for f in spec.inference_fields))
        refused = [k for k, _ in pairs if k.replace("-", "_") not in allowed]
        if refused:
            raise UserError(
                f"overrides: {refused} change what the weights were trained for; at inference only "
                f"{list(allowed)} may be overridden"
            )
        apply_overrides(config, pairs)
    config.model.pretrained_backbone = None  # the checkpoint has the weights
    try:
        weights = load_file(str(ckpt / MODEL_FILE))
    except Exception as exc:  # safetensors reports a damaged file without its name
        raise UserError(f"{ckpt / MODEL_FILE}: damaged weights file ({type(exc).__name__}: {exc}); use an earlier "
                        f"checkpoint of {ckpt.parent}") from None
    model = build_model(config)
    model.load_state_dict(weights)
    if dtype is not None:
        model = model.to(dtype)
    return model.to(device).eval(), config


def checkpoint_policy(path: str | os.PathLike) -> str:
    """The policy name a checkpoint (or the newest checkpoint of a run) was trained with (``"raven"`` for a
    config written before there was a choice)."""
    ckpt = latest_checkpoint(path)
    if ckpt is None:
        raise ValueError(f"path: no checkpoint ({MODEL_FILE} + {CONFIG_FILE}) under {os.fspath(path)!r}")
    return str(json.loads((ckpt / CONFIG_FILE).read_text()).get("policy", "raven"))


def check_checkpoint_policy(path: str | os.PathLike, policy: str | None) -> None:
    """Raise ``ValueError`` unless the checkpoint under ``path`` was trained with ``policy`` (``None``: any)."""
    if policy is None:
        return
    from raven.policies import get_policy

    expected = get_policy(policy).name
    found = checkpoint_policy(path)
    if found != expected:
        raise ValueError(f"--policy: expected a checkpoint of {expected!r}, but {os.fspath(path)!r} holds one of {found!r}")


def load_policy(
    path: str | os.PathLike,
    *,
    device: str | torch.device = "cpu",
    overrides: Sequence[str] = (),
    compile: bool = False,
    **policy_kwargs,
):
    """A ready closed-loop policy (:class:`raven.policy.RavenPolicy`, or the policy's own wrapper) from a
    checkpoint or run directory (newest checkpoint), with optional inference ``overrides`` (see :func:`load_model`).

    With ``compile``, the model's inference path is compiled with :func:`torch.compile`
    (``compile_inference``, RAVEN's models); the first chunk then takes the compile time.

    Raises:
        ValueError: ``compile`` for a policy whose model has no ``compile_inference``.
    """
    from raven.policies import get_policy

    model, config = load_model(path, device=device, overrides=overrides)
    if compile:
        if not callable(getattr(model, "compile_inference", None)):
            raise ValueError(f"compile: policy {config.policy!r} has no compiled inference path (compile_inference)")
        model.compile_inference()
    return get_policy(config.policy).closed_loop()(model, config, device=device, **policy_kwargs)
