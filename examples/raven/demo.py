"""The small end-to-end RAVEN job behind the README's main command (``bash scripts/demo.sh``).

1. collect scripted Lift demonstrations in robosuite (two cameras, camera parameters at every step),
2. train the ``cpu-small`` RAVEN preset for a few minutes,
3. evaluate it closed-loop on seeded episodes and print the success rate,
4. leave the loss curve (``loss.png``) and a rollout video with the predicted trajectory drawn in.

Everything goes to ``--out`` (default ``runs/demo``); running it again resumes each step.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def step(title: str, cmd: list[str], timings: dict[str, float]) -> None:
    print(f"\n== {title}\n$ {' '.join(cmd)}", flush=True)
    start = time.perf_counter()
    subprocess.run(cmd, check=True, env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    timings[title.split(" ", 2)[1]] = time.perf_counter() - start


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/demo"))
    p.add_argument("--task", default="Lift")
    p.add_argument("--demos", type=int, default=30)
    p.add_argument("--train-steps", type=int, default=2000)
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--workers", type=int, default=2)
    a = p.parse_args(argv)
    py = sys.executable
    data, runs = a.out / "data" / a.task.lower(), a.out / "runs"
    run_dir = runs / f"raven-{a.task.lower()}"
    timings: dict[str, float] = {}

    step("1/3 collect demonstrations", [py, str(HERE / "collect.py"), "--task", a.task, "--episodes", str(a.demos),
                                        "--out", str(data), "--workers", str(a.workers)], timings)
    step("2/3 train RAVEN (cpu-small)", [py, str(HERE / "train.py"), "--dataset", str(data), "--preset", "cpu-small",
                                         f"train.steps={a.train_steps}", f"train.run_name={run_dir.name}",
                                         f"train.runs_dir={runs}"], timings)
    eval_dir = run_dir / f"eval-{a.task}"
    step("3/3 evaluate", [py, str(HERE / "eval.py"), "--checkpoint", str(run_dir), "--task", a.task,
                          "--episodes", str(a.eval_episodes), "--workers", str(a.workers), "--videos", "2",
                          "--out", str(eval_dir)], timings)
    result = json.loads((eval_dir / "result.json").read_text())
    rate = result["success_rate"]
    print(f"\nRAVEN cpu-small on {a.task}: {100 * rate['rate']:.0f}% success "
          f"[{100 * rate['low']:.0f}, {100 * rate['high']:.0f}] over {rate['trials']} seeded episodes")
    print("time: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in timings.items()))
    print(f"loss curve: {run_dir / 'loss.png'}")
    videos = sorted((eval_dir / "videos").glob("*.mp4"))
    print(f"rollout videos: {', '.join(map(str, videos)) or 'none'}")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from raven.cli import run_main

    run_main(main)
