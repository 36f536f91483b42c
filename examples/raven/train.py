"""Train a policy on a dataset in the RAVEN episode format: RAVEN, or any policy registered in
:mod:`raven.policies` (``--policy diffpo``, ``bc``, ``raven-abs``, ...).

Usage::

    python examples/raven/train.py --dataset data/lift --preset cpu-small
    python examples/raven/train.py --dataset data/lift --preset paper --train.steps 100000 model.num_heads=8
    torchrun --nproc_per_node 2 examples/raven/train.py --dataset data/lift --preset paper   # DDP

Overrides are ``--section.field value`` or ``section.field=value`` for any field of the policy's
sections (shared: ``model``, ``data``, ``train``; its own: ``flow`` for RAVEN, ``diffpo``, ``bc``, ...);
``train.py --policy NAME --help`` lists them all with their defaults. The run goes to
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
    from raven.policies import available_policies, get_policy

    parser = argparse.ArgumentParser(
        description="Train a policy (RAVEN or any registered in raven.policies) on a dataset.",
        epilog="Other arguments are config overrides: --section.field value or section.field=value; "
               "--policy NAME --help lists every field of that policy with its default.",
        add_help=False,
    )
    parser.add_argument("-h", "--help", action="store_true", help="show this help (with every config field) and exit")
    parser.add_argument("--dataset", help="dataset directory (RAVEN episode format); required")
    parser.add_argument("--preset", default="cpu-small", choices=["cpu-small", "paper"])
    parser.add_argument("--policy", default="raven", choices=available_policies(),
                        help="the policy to train (same data, loop, checkpoints and eval for every one)")
    runs = parser.add_mutually_exclusive_group()
    runs.add_argument("--resume", dest="run_mode", action="store_const", const="resume", default="auto",
                      help="resume the run even if its dataset or config changed (default: refuse a changed run)")
    runs.add_argument("--new-run", dest="run_mode", action="store_const", const="new",
                      help="start a new run beside an existing one of the same name (<name>-2, ...)")
    args, overrides = parser.parse_known_args(argv)
    if args.help:
        from raven.policies.help import config_help

        print(parser.format_help())
        print(f"Config fields of --policy {args.policy} (defaults of --preset {args.preset}):\n")
        print("\n".join(line.rstrip() for line in config_help(args.policy, args.preset).splitlines()))
        raise SystemExit(0)
    if not args.dataset:
        parser.error("the following arguments are required: --dataset")

    # 1. configuration: a preset (with the policy's own adjustments), the dataset, then the overrides
    cfg = preset(args.preset, policy=args.policy)
    cfg.data.dataset = args.dataset
    apply_overrides(cfg, overrides)
    if not cfg.train.run_name:
        prefix = "" if cfg.policy == "raven" else f"{get_policy(cfg.policy).name}-"
        cfg.train.run_name = f"{prefix}{cfg.preset}-{Path(args.dataset).resolve().name}"

    # 2. train (resumes from runs/<name>/checkpoints when present); see raven/training.py
    run_dir = train(cfg, run_mode=args.run_mode)
    print(f"run directory: {run_dir}")
    return run_dir


if __name__ == "__main__":
    from raven.cli import run_main

    run_main(main)
