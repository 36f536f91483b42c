"""Train a RAVEN policy (or, with ``--policy diffpo``, the Diffusion Policy baseline) on a dataset in the RAVEN
episode format.

Usage::

    python examples/raven/train.py --dataset data/lift --preset cpu-small
    python examples/raven/train.py --dataset data/lift --preset paper --train.steps 100000 model.num_heads=8
    torchrun --nproc_per_node 2 examples/raven/train.py --dataset data/lift --preset paper   # DDP

Overrides are ``--section.field value`` or ``section.field=value`` for any field of
:mod:`raven.config` (sections ``model``, ``flow``, ``data``, ``train``, ``diffpo``). The run goes to
``runs/<train.run_name>/`` (default ``<preset>-<dataset name>``): ``config.json``, ``metrics.csv``,
``loss.png`` and ``checkpoints/step_XXXXXXXX/`` (``model.safetensors`` + ``config.json`` for
deployment, plus the training state). Running the same command again resumes from the newest
checkpoint; with ``--train.resume false`` a run directory that already holds checkpoints is refused
(give a new ``--train.run_name`` to start over).

Deploy with ``raven.checkpoint.load_policy("runs/<name>")``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

# make `raven` importable when run as a script from anywhere
sys.path.insert(0, str(Path(__file__).resolve().parent))

from raven.config import apply_overrides, preset  # noqa: E402
from raven.training import train  # noqa: E402


def main(argv: list[str] | None = None) -> Path:
    parser = argparse.ArgumentParser(
        description="Train a RAVEN policy.",
        epilog="Other arguments are config overrides: --section.field value or section.field=value.",
    )
    parser.add_argument("--dataset", required=True, help="dataset directory (RAVEN episode format)")
    parser.add_argument("--preset", default="cpu-small", choices=["cpu-small", "paper"])
    parser.add_argument("--policy", default="raven", choices=["raven", "diffpo"],
                        help="raven, or the Diffusion Policy baseline (same data, loop, checkpoints and eval)")
    args, overrides = parser.parse_known_args(argv)

    # 1. configuration: a preset, the dataset, then the command-line overrides
    cfg = preset(args.preset)
    cfg.policy = args.policy
    cfg.data.dataset = args.dataset
    apply_overrides(cfg, overrides)
    if not cfg.train.run_name:
        prefix = "" if cfg.policy == "raven" else f"{cfg.policy}-"
        cfg.train.run_name = f"{prefix}{cfg.preset}-{Path(args.dataset).resolve().name}"

    # 2. train (resumes from runs/<name>/checkpoints when present); see raven/training.py
    run_dir = train(cfg)
    print(f"run directory: {run_dir}")
    return run_dir


if __name__ == "__main__":
    from raven.cli import run_main

    run_main(main)
