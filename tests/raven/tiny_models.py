"""Tiny model settings shared by the RAVEN tests that build a real ``RavenModel`` but not its size.

``shrink_raven(cfg)`` sets a ``cpu-small`` configuration to the smallest RAVEN the export and the
deployment-loop tests run: ``8s+8v+8p`` features, 2 heads, backbone widths 8/8/16/16, 56 x 56 crops
and 2 flow steps. Imported as a sibling module (``from tiny_models import shrink_raven``), like
``tests/nn/nn_strategies.py``.

``one_camera_bc_config()`` is the ``cpu-small`` ``bc`` policy on one pinhole camera ``front`` and one arm, the
checkpoint of the script tests that need one saved (``eval.py``'s and ``deploy.py``'s argument checks).

``tiny_run_config(dataset, runs, *overrides)`` is the smallest training run of the run-handling tests (identity,
failures, the time budget): 4s+2v+2p features on 28 x 28 crops, batch 2, one thread, no validation split.
"""

from __future__ import annotations

from pathlib import Path

from raven.config import Config, apply_overrides, preset

TINY_CROP = 56


def shrink_raven(cfg: Config) -> Config:
    """Shrink ``cfg``'s model and flow sections in place to the tiny test model; returns ``cfg``."""
    cfg.model.crop_size = TINY_CROP
    cfg.model.backbone_widths = (8, 8, 16, 16)
    cfg.model.feature_type = "8s+8v+8p"
    cfg.model.num_heads = 2
    cfg.flow.num_steps = 2
    return cfg


def one_camera_bc_config() -> Config:
    """``preset("cpu-small", policy="bc")`` on the camera ``front`` (pinhole) and the arm ``robot0`` (2 gripper dims)."""
    cfg = preset("cpu-small", policy="bc")
    cfg.model.cameras, cfg.model.camera_models, cfg.model.robots, cfg.model.gripper_dims = ("front",), ("pinhole",), ("robot0",), (2,)
    return cfg


TINY_RUN = [
    "--model.backbone_widths", "8,8,8,8", "--model.feature_type", "4s+2v+2p", "--model.num_heads", "2",
    "--model.encoder_blocks", "1", "--model.decoder_blocks", "1", "--model.time_embedding_dim", "8",
    "--model.crop_size", "28", "--train.threads", "1", "--train.progress", "false", "--train.batch_size", "2",
    "--data.val_fraction", "0", "--train.warmup_steps", "1",
]  # fmt: skip


def tiny_run_config(dataset: Path, runs: Path, *overrides: str) -> Config:
    """A ``cpu-small`` config of the tiny training run ``runs/run`` on ``dataset``, then ``overrides``."""
    cfg = preset("cpu-small")
    cfg.data.dataset = str(dataset)
    apply_overrides(cfg, TINY_RUN + ["--train.runs_dir", str(runs), "--train.run_name", "run", *overrides])
    return cfg
