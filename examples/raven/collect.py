"""Collect scripted-expert demonstrations in robosuite into a RAVEN dataset.

Example::

    python examples/raven/collect.py --task Lift --episodes 200 --out data/lift --workers 2
    python examples/raven/collect.py --task TwoArmLift --episodes 50 --out data/twoarmlift --height 128 --width 128

Runs the task's scripted expert on seeded episodes (seed, seed + 1, ...) in worker processes, keeps the successful
ones and writes them, with RGB from every camera and the camera parameters at every step, as a RAVEN dataset
(``docs/raven/robosuite.rst``). Running the same command again resumes: seeds already in the dataset are skipped.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("MUJOCO_GL", "egl")


def main(argv: list[str] | None = None) -> int:
    from raven.sim.tasks import get_task, task_names

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--task", required=True, choices=task_names())
    parser.add_argument("--episodes", type=int, required=True, help="successful episodes the dataset should hold")
    parser.add_argument("--out", required=True, type=Path, help="dataset directory (created or resumed)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes (0: in this process)")
    parser.add_argument("--cameras", nargs="+", default=None, help="camera names (default: the task's cameras)")
    parser.add_argument("--height", type=int, default=84)
    parser.add_argument("--width", type=int, default=84)
    parser.add_argument("--robots", nargs="+", default=["Panda"], help="robot name, or one per arm")
    parser.add_argument("--seed", type=int, default=0, help="first episode seed")
    parser.add_argument("--max-attempts", type=int, default=None, help="seeds to try at most (default 2N + 10)")
    parser.add_argument("--horizon", type=int, default=None, help="episode step limit (default: per task)")
    parser.add_argument("--control-mode", choices=["delta", "absolute"], default="delta")
    parser.add_argument("--settle-steps", type=int, default=0, help="steps recorded after the first success")
    parser.add_argument("--no-fast-render", action="store_true", help="keep MuJoCo's multisampling (slower)")
    parser.add_argument("--compression", choices=["gzip", "lzf", "none"], default="gzip")
    parser.add_argument("--viewpoint", action="store_true", help="orbit the agent-view camera at every reset (+-40 yaw, +-20 pitch)")
    parser.add_argument("--render-retries", type=int, default=2,
                        help="reruns of an episode whose frames cannot be rendered, in a rebuilt environment")
    parser.add_argument("--action-noise", default=None, metavar="KEY=VALUE,...",
                        help="disturb the executed actions, record the expert's (DART): e.g. "
                             "pos_std=0.004,rot_std=0.03,correlation_steps=10 (metres, radians, steps)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)

    from raven.sim.action_noise import parse_action_noise
    from raven.sim.collect import collect

    spec = get_task(args.task)
    try:
        action_noise = parse_action_noise(args.action_noise)
    except ValueError as e:
        parser.error(str(e))
    robots = args.robots[0] if len(args.robots) == 1 else args.robots
    if not isinstance(robots, str) and len(robots) != spec.num_robots:
        parser.error(f"--robots: {args.task} needs {spec.num_robots} robot(s), got {args.robots}")
    result = collect(
        args.task,
        args.episodes,
        args.out,
        workers=args.workers,
        cameras=args.cameras,
        height=args.height,
        width=args.width,
        robots=robots,
        seed=args.seed,
        max_attempts=args.max_attempts,
        control_mode=args.control_mode,
        horizon=args.horizon,
        settle_steps=args.settle_steps,
        fast_render=not args.no_fast_render,
        compression=None if args.compression == "none" else args.compression,
        progress=not args.no_progress,
        viewpoint=args.viewpoint,
        render_retries=args.render_retries,
        action_noise=action_noise,
    )
    tried = len(result.outcomes)
    print(
        f"{args.task}: wrote {result.written} episodes in {result.seconds:.1f} s "
        f"({tried} tried, {len(result.failed_seeds)} failed, {result.skipped} seeds already present); "
        f"the dataset holds {result.total} of {args.episodes} at {args.out}"
    )
    if result.failed_seeds:
        print(f"failed seeds: {result.failed_seeds}")
    retried = [o.seed for o in result.outcomes if o.render_retries]
    if retried:
        print(f"seeds rerun in a rebuilt environment after a render failure: {retried}")
    return 0 if result.total >= args.episodes else 1


if __name__ == "__main__":
    from raven.cli import run_main

    raise SystemExit(run_main(main))
