"""Run a trained policy (RAVEN or any registered one: the checkpoint names it) on an arm (real, or the robosuite
stand-in).

Usage::

    python examples/raven/deploy.py --checkpoint runs/pick/ --config examples/raven/configs/ur5_real.yaml
    python examples/raven/deploy.py --checkpoint runs/pick/ --config examples/raven/configs/ur5_sim.yaml --max-steps 50
    python examples/raven/deploy.py --onnx pick.onnx --config examples/raven/configs/ur5_real.yaml   # onnxruntime
    python examples/raven/deploy.py --checkpoint runs/pick/ --config examples/raven/configs/ur5_real.yaml --compile

A fixed-rate loop (``rate_hz``, 5 Hz by default) grabs synchronised frames with their calibrated camera parameters,
runs the policy (a chunk of 16 absolute targets, the first ``n_action_steps = 8`` executed) and streams each target
through the safety filter (workspace box, per-step translation / rotation limits) to the arm. It stops on Ctrl-C,
SIGTERM, a stale or unsynchronised camera, or any error, and the arm is stopped in every case.

With ``inference: {mode: async}`` in the config, the next chunk is predicted in the background while the current
one executes, and overlapping chunks are blended (``blending: none | ensemble | crossfade``).

Start with ``--dry-run`` on a new setup: everything runs but nothing is commanded; the targets are printed.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the `raven` package next to this script

from raven.real.config import load_config  # noqa: E402


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", help="checkpoint or run directory (the newest checkpoint is used)")
    src.add_argument("--onnx", help="an exported RAVEN policy (raven.export.export_onnx), run with onnxruntime")
    p.add_argument("--config", required=True, help="robot.yaml (backends, calibration, safety limits)")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many control steps")
    p.add_argument("--dry-run", action="store_true", help="run everything but never command the arm")
    p.add_argument("--device", default=None, help="torch device of the policy (default: the config's)")
    p.add_argument("--no-home", action="store_true", help="do not move to robot.home before starting")
    p.add_argument("--policy", default=None, help="the policy the checkpoint must hold (default: whichever it holds)")
    p.add_argument("--compile", action="store_true",
                   help="compile the policy's inference path with torch.compile (RAVEN; compiled before the loop starts)")
    p.add_argument("-v", "--verbose", action="store_true", help="log every step")
    return p.parse_args(argv)


def check_policy_matches(policy: Any, hardware: Any) -> None:
    """The policy's cameras and robots must be served by the hardware (names as in training)."""
    mc = policy.config.model
    missing = [c for c in mc.cameras if c not in hardware.cameras]
    if missing:
        raise SystemExit(
            f"the policy was trained with cameras {list(mc.cameras)} but the config provides "
            f"{sorted(hardware.cameras)}: name the cameras as in the training data"
        )
    if list(mc.robots) != [hardware.arm.name]:
        raise SystemExit(f"the policy drives robots {list(mc.robots)} but the config's arm is {hardware.arm.name!r}")
    dims = tuple(getattr(mc, "gripper_dims", ()) or ())
    if dims:
        have = int(np.asarray(hardware.arm.read_state().gripper).reshape(-1).shape[0])
        if dims[0] != have:
            raise SystemExit(
                f"the policy was trained with a {dims[0]}-number gripper state (model.gripper_dims = {list(dims)}) but "
                f"arm {hardware.arm.name!r} reports {have}: train on data recorded with this gripper backend"
            )
    models = dict(zip(mc.cameras, mc.camera_models))
    for name in mc.cameras:
        frame = hardware.cameras[name].grab()
        if models.get(name) and frame.model != models[name]:
            raise SystemExit(f"camera {name!r} is {frame.model} here but {models[name]} in the training data")


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.compile and args.onnx:
        raise SystemExit("--compile: compiles a --checkpoint's PyTorch model; an --onnx policy runs in onnxruntime")
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from raven.checkpoint import check_checkpoint_policy, load_policy
    from raven.real.control_loop import ControlLoop
    from raven.real.factory import build_hardware, build_safety, move_home

    config = load_config(args.config)
    if args.onnx:
        from raven.export import load_onnx_policy

        policy = load_onnx_policy(args.onnx, n_action_steps=config.n_action_steps)
    else:
        check_checkpoint_policy(args.checkpoint, args.policy)
        policy = load_policy(args.checkpoint, device=args.device or config.device, n_action_steps=config.n_action_steps,
                             compile=args.compile)

    def on_sigterm(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)

    def on_step(info: Any) -> None:
        if args.verbose or args.dry_run:
            for name, cmd in info.commands.items():
                a = cmd.to_action()
                flags = [k for k, v in vars(info.reports[name]).items() if v is True]
                print(f"step {info.index:4d} {name}: target {a['target_pos'].round(4).tolist()} "
                      f"quat {a['target_quat_wxyz'].round(4).tolist()} gripper {a['gripper'][0]:+.2f} "
                      f"policy {info.policy_seconds * 1000:.0f} ms {' '.join(flags)}")

    try:
        with build_hardware(config) as hw:
            check_policy_matches(policy, hw)
            if not args.no_home and not args.dry_run:
                move_home(hw.arm, config, build_safety(config))  # checked against the workspace box first
            loop = ControlLoop(hw.arm, hw.cameras, policy, build_safety(config), rate_hz=config.rate_hz,
                               n_action_steps=config.n_action_steps, max_steps=args.max_steps, dry_run=args.dry_run,
                               on_step=on_step, inference=config.inference)
            if args.compile:
                print(f"compiled the inference path in {loop.warm_up():.0f} s (one prediction, nothing commanded)")
            result = loop.run()
    finally:
        signal.signal(signal.SIGTERM, previous)
    mean_tick = sum(result.tick_seconds) / max(1, len(result.tick_seconds))
    print(f"{result.reason}: {result.steps} steps, {result.overruns} overruns, {result.modified_commands} commands "
          f"limited by the safety filter, mean step {mean_tick * 1000:.0f} ms"
          + (f", {result.chunks} chunks, {result.starved_ticks} ticks waited for one" if result.chunks else "")
          + (f"; {result.error}" if result.error else ""))
    return 0 if result.reason in ("max_steps", "interrupted", "stopped") else 1


if __name__ == "__main__":
    from raven.cli import run_main

    sys.exit(run_main(main))
