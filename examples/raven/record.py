"""Record teleoperated demonstrations into a RAVEN dataset (real arm, or the robosuite stand-in).

Usage::

    python examples/raven/record.py --config examples/raven/configs/ur5_real.yaml --episodes 50
    python examples/raven/record.py --config examples/raven/configs/ur5_sim.yaml --dataset /tmp/demos --episodes 2

Keyboard (``teleop.type: keyboard``): Enter starts an episode and Enter again ends and keeps it; ``x`` discards it;
``y`` marks it a success; ``w/s a/d r/f`` move the gripper along x / y / z (world frame), ``i/k j/l u/o`` rotate it;
space opens / closes the gripper; ``q`` quits. SpaceMouse (``teleop.type: spacemouse``): push / twist the cap; the
left button toggles the gripper, the right one starts / ends an episode.

Every step stores the frames with the intrinsics, distortion and camera-to-world extrinsics they were taken with
and the commanded absolute target. Finished episodes are on disk the moment they end: Ctrl-C drops only the
unfinished one.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
from pathlib import Path
from typing import Any, Sequence

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the `raven` package next to this script

from raven.real.config import load_config  # noqa: E402


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", required=True, help="robot.yaml (backends, calibration, safety, teleop, recording)")
    p.add_argument("--dataset", default=None, help="dataset directory (default: recording.dataset of the config)")
    p.add_argument("--task", default=None, help="task name stored in the dataset (default: recording.task)")
    p.add_argument("--episodes", type=int, default=None, help="stop after this many kept episodes")
    p.add_argument("--teleop", choices=["keyboard", "spacemouse", "random"], default=None,
                   help="override teleop.type of the config")
    p.add_argument("--no-wait", action="store_true", help="start each episode at once, without a 'start' event")
    p.add_argument("-v", "--verbose", action="store_true")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from raven.data import DatasetMeta, DatasetWriter
    from raven.real.factory import build_hardware, build_safety, build_teleop, move_home
    from raven.real.recorder import DemoRecorder

    config = load_config(args.config)
    if args.teleop:
        config.teleop.type = args.teleop
    rec_cfg = config.recording
    dataset = Path(args.dataset) if args.dataset else config.resolve(rec_cfg.dataset)
    task = args.task or rec_cfg.task

    def on_sigterm(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_sigterm)
    try:
        with build_hardware(config) as hw:
            camera_models = {name: cam.grab().model for name, cam in hw.cameras.items()}
            meta = DatasetMeta(
                task=task, control_freq=config.rate_hz, camera_models=camera_models, robot_names=[hw.arm.name],
                metadata={
                    "backend": config.backend,
                    "robot": config.sim.robot if config.backend == "sim" else config.robot.type,
                    "calibration": str(config.calibration_path or ""),
                    "safety": {k: list(v) if isinstance(v, tuple) else v for k, v in vars(config.safety).items()},
                },
            )
            writer = DatasetWriter(dataset, meta, compression=rec_cfg.compression)
            move_home(hw.arm, config, build_safety(config))  # checked against the workspace box first
            teleop = build_teleop(config, episodes=args.episodes or 1)
            with teleop:
                recorder = DemoRecorder(
                    hw.arm, hw.cameras, teleop, writer, build_safety(config), rate_hz=config.rate_hz,
                    max_episode_steps=rec_cfg.max_episode_steps, wait_for_start=not args.no_wait,
                    metadata={"task": task},
                )
                result = recorder.run(args.episodes)
    finally:
        signal.signal(signal.SIGTERM, previous)
    print(f"{result.reason}: kept episodes {result.episodes} in {dataset}, dropped {result.discarded}"
          + (f"; {result.error}" if result.error else ""))
    return 0 if result.reason in ("done", "quit", "interrupted") else 1


if __name__ == "__main__":
    from raven.cli import run_main

    sys.exit(run_main(main))
