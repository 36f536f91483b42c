"""Closed-loop evaluation of a trained policy (RAVEN or any registered one: the checkpoint names it) in robosuite.

    python examples/raven/eval.py --checkpoint runs/lift/checkpoints --task Lift --episodes 50

Episodes are seeded (episode i starts from seed base_seed + i), run in parallel worker processes, and
summarised as a success rate with a 95% Wilson confidence interval in a JSON file next to the videos, with
the rate at which the task's object was lifted (the first stage of every task) beside it.
``--viewpoint`` orbits the agent-view camera at every reset (+-40 deg yaw, +-20 deg pitch); ``--world-frame``
expresses every observation and action in a random world frame (an SE(3)-equivariant policy is unaffected).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from raven.atomic import atomic_write_text  # noqa: E402
from raven.eval.rollout import EvalSettings, evaluate  # noqa: E402
from raven.eval.stats import SuccessRate  # noqa: E402


def parse_args(argv: list[str] | None = None) -> tuple[EvalSettings, Path]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="checkpoint directory or run directory (newest checkpoint)")
    p.add_argument("--task", default="Lift")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seed", type=int, default=100_000, help="seed of episode 0")
    p.add_argument("--max-steps", default=None,
                   help="step limit of an episode: a number, or 'benchmark' for the maximum episode length of prior "
                        "work (Diffusion Policy, EquiDiffPo: 400 on Lift, Stack, PickPlaceCan, NutAssemblySquare), "
                        "which the RAVEN paper adopts (default: the task's horizon, shorter)")
    p.add_argument("--robots", nargs="+", default=["Panda"])
    p.add_argument("--cameras", nargs="+", default=None, help="default: the cameras the policy was trained on")
    p.add_argument("--height", type=int, default=84)
    p.add_argument("--width", type=int, default=84)
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--viewpoint", action="store_true", help="perturb the agent-view camera at every reset")
    p.add_argument("--world-frame", action="store_true", help="express everything in a random world frame")
    p.add_argument("--videos", type=int, default=3, help="record this many of the first episodes")
    p.add_argument("--out", default=None, help="output directory (default: <checkpoint>/eval_<task>)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--policy", default=None, help="the policy the checkpoint must hold (default: whichever it holds)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="inference setting to change, e.g. flow.sample_noise_scale=0 or model.n_action_steps=4 "
                        "(repeatable; only settings the weights do not depend on)")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    from raven.checkpoint import check_checkpoint_policy
    from raven.sim.tasks import eval_horizon

    try:
        max_steps = eval_horizon(a.task, a.max_steps)
    except ValueError as exc:
        p.error(str(exc))
    check_checkpoint_policy(a.checkpoint, a.policy)
    out = Path(a.out) if a.out else Path(a.checkpoint) / f"eval_{a.task}{'_viewpoint' if a.viewpoint else ''}{'_worldframe' if a.world_frame else ''}"
    settings = EvalSettings(
        checkpoint=a.checkpoint,
        task=a.task,
        episodes=a.episodes,
        base_seed=a.seed,
        max_steps=max_steps,
        robots=a.robots[0] if len(a.robots) == 1 else a.robots,
        cameras=a.cameras,
        height=a.height,
        width=a.width,
        workers=a.workers,
        viewpoint=a.viewpoint,
        world_frame=a.world_frame,
        videos=a.videos,
        video_dir=str(out / "videos"),
        device=a.device,
        overrides=tuple(a.overrides),
    )
    settings.progress = not a.no_progress  # type: ignore[attr-defined]
    return settings, out


def main(argv: list[str] | None = None) -> dict:
    settings, out = parse_args(argv)
    results = evaluate(settings, progress=getattr(settings, "progress", True))
    rate = SuccessRate.from_outcomes([r.success for r in results])
    lifted = SuccessRate.from_outcomes([r.lifted for r in results])
    payload = {
        "settings": {k: v for k, v in asdict(settings).items() if k != "policy_loader"},
        "success_rate": rate.to_dict(),
        "lifted_rate": lifted.to_dict(),
        "episodes": [asdict(r) for r in results],
    }
    atomic_write_text(out / "result.json", json.dumps(payload, indent=2))
    print(f"{settings.task}: success {rate}, object lifted {lifted}  -> {out / 'result.json'}")
    return payload


if __name__ == "__main__":
    from raven.cli import run_main

    run_main(main)
