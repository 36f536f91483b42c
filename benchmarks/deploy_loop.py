"""Closed-loop deployment on the simulated arm: synchronous against asynchronous inference and the chunk blendings.

For each mode (``sync``, ``async:none``, ``async:ensemble``, ``async:crossfade``) and each episode seed, the real
deployment loop (:class:`raven.real.control_loop.ControlLoop`: frames with camera parameters -> policy -> safety
filter -> arm) drives a robosuite task through :mod:`raven.real.sim_backend` at ``--rate`` ticks per second (the
rate the policy was trained at: 20 Hz for the robosuite datasets, 5 Hz for the paper's real-robot ones) and the
script reports per mode:

- overruns per minute of wall time (ticks longer than the period: the simulation's own step and rendering count
  too, as a real arm's driver and cameras would) and the longest tick;
- the largest jump of the commanded target between two consecutive ticks at chunk boundaries (position in mm,
  orientation in degrees), and for comparison the largest jump inside chunks;
- the success rate (the task's success at any tick, as in evaluation).

``--added-latency-ms`` sleeps in every chunk prediction, to see what a slower computer or preset does to the same
trained policy; ``--compile`` compiles its inference path first (``RavenModel.compile_inference``).

Usage (from the repository root)::

    PYTHONPATH=. python benchmarks/deploy_loop.py --checkpoint RUN --task Lift --robot Panda --episodes 5
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples" / "raven"))

from geotok.groups.so3 import geodesic_angle, quat_wxyz_to_matrix  # noqa: E402
from raven.checkpoint import load_policy  # noqa: E402
from raven.real.async_inference import InferenceSettings  # noqa: E402
from raven.real.control_loop import ControlLoop  # noqa: E402
from raven.real.safety import SafetyFilter, SafetyLimits  # noqa: E402
from raven.real.sim_backend import SimRobot  # noqa: E402

MODES = ("sync", "async:none", "async:ensemble", "async:crossfade")


def settings_of(mode: str) -> InferenceSettings:
    if mode == "sync":
        return InferenceSettings()
    kind, blending = mode.split(":")
    return InferenceSettings(kind, blending)


def run_episode(args: argparse.Namespace, policy, mode: str, seed: int) -> dict:
    mc = policy.config.model
    sim = SimRobot(args.task, args.robot, list(mc.cameras), height=args.size, width=args.size, seed=seed,
                   control_freq=int(args.rate))
    sim.connect()
    limits = SafetyLimits(workspace_min=tuple(args.workspace_min), workspace_max=tuple(args.workspace_max),
                          max_translation_per_step=args.max_translation, max_rotation_per_step=args.max_rotation,
                          stale_frame_timeout_s=5.0, sync_tolerance_s=1.0)
    pos, quat, boundary = [], [], []

    def on_step(info) -> None:
        a = info.action["robot0"]
        pos.append(np.asarray(a["target_pos"], np.float64))
        quat.append(np.asarray(a["target_quat_wxyz"], np.float64))
        boundary.append(info.chunk.new_chunk if info.chunk is not None else info.index % args.n_action_steps == 0)

    loop = ControlLoop(sim.arm("robot0"), {c: sim.camera(c) for c in mc.cameras}, policy, SafetyFilter(limits),
                       rate_hz=args.rate, n_action_steps=args.n_action_steps, max_steps=args.max_steps,
                       on_step=on_step, should_stop=lambda: sim.success, inference=settings_of(mode))
    warm_up_s = loop.warm_up() if args.compile else None  # the first episode's compiles; later ones predict once
    t0 = time.perf_counter()
    result = loop.run()
    wall = time.perf_counter() - t0
    sim.close()
    p, q = np.array(pos), np.array(quat)
    dp = np.linalg.norm(np.diff(p, axis=0), axis=-1)
    R = quat_wxyz_to_matrix(torch.as_tensor(q))
    dr = geodesic_angle(R[1:], R[:-1]).numpy()
    at = np.array(boundary[1:], bool)  # the step into tick t is a boundary step when tick t starts a new chunk
    return {"mode": mode, "seed": seed, "steps": result.steps, "reason": result.reason, "success": bool(sim.success),
            "wall_s": wall, "warm_up_s": warm_up_s, "overruns": result.overruns,
            "longest_tick_ms": 1e3 * max(result.tick_seconds, default=0.0), "chunks": result.chunks, "starved": result.starved_ticks,
            "jump_mm_boundary": 1e3 * float(dp[at].max(initial=0.0)), "jump_mm_inside": 1e3 * float(dp[~at].max(initial=0.0)),
            "jump_deg_boundary": math.degrees(float(dr[at].max(initial=0.0))),
            "jump_deg_inside": math.degrees(float(dr[~at].max(initial=0.0)))}


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--task", default="Lift")
    p.add_argument("--robot", default="Panda")
    p.add_argument("--size", type=int, default=84)
    p.add_argument("--rate", type=float, default=20.0, help="ticks per second (the policy's training rate)")
    p.add_argument("--n-action-steps", type=int, default=8)
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--seed", type=int, default=100000)
    p.add_argument("--max-steps", type=int, default=200)
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--workspace-min", type=float, nargs=3, default=(-0.6, -0.6, 0.75))
    p.add_argument("--workspace-max", type=float, nargs=3, default=(0.6, 0.6, 1.4))
    p.add_argument("--max-translation", type=float, default=0.05)
    p.add_argument("--max-rotation", type=float, default=0.5)
    p.add_argument("--json", default=None, help="also write every episode's figures here")
    p.add_argument("--compile", action="store_true", help="compile the policy's inference path (torch.compile)")
    p.add_argument("--added-latency-ms", type=float, default=0.0,
                   help="sleep this long in every chunk prediction: a slower computer or preset with the same policy")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    policy = load_policy(a.checkpoint, n_action_steps=a.n_action_steps, compile=a.compile)  # reset by every loop
    if a.added_latency_ms > 0:
        predict = policy.model.predict_absolute

        def slower(*args, **kwargs):
            out = predict(*args, **kwargs)
            time.sleep(a.added_latency_ms / 1e3)
            return out

        policy.model.predict_absolute = slower  # this instance only
    rows = []
    for mode in a.modes.split(","):
        for e in range(a.episodes):
            r = run_episode(a, policy, mode, a.seed + e)
            rows.append(r)
            print(json.dumps(r), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    print(f"\n{a.task} with {a.robot}, {a.rate:g} Hz, {a.episodes} episodes per mode of at most {a.max_steps} ticks, "
          f"{torch.get_num_threads()} torch thread(s)" + (", compiled inference" if a.compile else "")
          + (f", {a.added_latency_ms:g} ms added to every prediction" if a.added_latency_ms else ""))
    print(f"{'mode':16} {'success':>8} {'overruns/min':>12} {'longest tick ms':>15} {'jump mm (boundary / inside)':>28} "
          f"{'jump deg (boundary / inside)':>29} {'starved':>7}")
    for mode in a.modes.split(","):
        rs = [r for r in rows if r["mode"] == mode]
        minutes = sum(r["wall_s"] for r in rs) / 60
        print(f"{mode:16} {sum(r['success'] for r in rs):4d}/{len(rs):<3d} {sum(r['overruns'] for r in rs) / minutes:12.1f} "
              f"{max(r['longest_tick_ms'] for r in rs):15.0f} "
              f"{max(r['jump_mm_boundary'] for r in rs):13.1f} / {max(r['jump_mm_inside'] for r in rs):<12.1f} "
              f"{max(r['jump_deg_boundary'] for r in rs):14.2f} / {max(r['jump_deg_inside'] for r in rs):<12.2f} "
              f"{sum(r['starved'] for r in rs):7d}")


if __name__ == "__main__":
    main()
