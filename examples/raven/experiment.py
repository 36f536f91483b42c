"""RAVEN vs the Diffusion Policy baseline: nominal, viewpoint-perturbed and world-frame-changed evaluations.

    python examples/raven/experiment.py                      # cpu-small grid (this 2-core machine)
    python examples/raven/experiment.py --preset paper --tasks Stack PickPlaceCan NutAssemblySquare TwoArmLift \
        --demos 10 50 100 --eval-episodes 50                 # a GPU machine

For every task it collects scripted demonstrations twice (nominal cameras, and with the agent-view camera
orbited at every reset), trains RAVEN and the baseline on the first N demonstrations of each with the same
budget, and evaluates

- ``nominal``:     nominal data, nominal evaluation;
- ``viewpoint``:   viewpoint-perturbed data and evaluation (the paper's Table 3);
- ``world-frame``: the nominal policies evaluated with every observation and action expressed in a random
  world frame (an SE(3)-equivariant policy scores as in ``nominal``; a non-equivariant one need not).

Each step is a call of the same scripts a user runs (collect.py, train.py, eval.py), so every number in the
table can be reproduced one at a time. Finished steps are skipped when the command is run again.
Outputs in ``--out``: ``results.md`` (success rates with 95% Wilson intervals), ``results.json``, ``results.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from raven.atomic import atomic_write_text  # noqa: E402
from raven.eval.stats import SuccessRate  # noqa: E402

CONDITIONS = ("nominal", "viewpoint", "world-frame")


@dataclass(frozen=True)
class Cell:
    task: str
    demos: int
    policy: str
    condition: str


def run(cmd: list[str], log: Path) -> None:
    """Run one step, teeing its output into ``log``; a failure stops the experiment."""
    log.parent.mkdir(parents=True, exist_ok=True)
    print("$", " ".join(cmd), flush=True)
    with open(log, "a") as f:
        proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    if proc.returncode:
        raise SystemExit(f"step failed ({proc.returncode}); see {log}")


def collect(args: argparse.Namespace, task: str, viewpoint: bool) -> Path:
    out = args.out / "data" / f"{task}{'-viewpoint' if viewpoint else ''}"
    cmd = [sys.executable, str(HERE / "collect.py"), "--task", task, "--episodes", str(max(args.demos)), "--out", str(out),
           "--workers", str(args.workers), "--seed", str(args.seed), "--no-progress"]
    if viewpoint:
        cmd.append("--viewpoint")
    run(cmd, args.out / "logs" / f"collect-{out.name}.log")
    return out


def train(args: argparse.Namespace, dataset: Path, demos: int, policy: str) -> Path:
    name = f"{policy}-{dataset.name}-{demos}demos"
    run_dir = args.out / "runs" / name
    cmd = [sys.executable, str(HERE / "train.py"), "--dataset", str(dataset), "--preset", args.preset, "--policy", policy,
           f"data.max_episodes={demos}", f"train.run_name={name}", f"train.runs_dir={args.out / 'runs'}",
           "train.progress=false"]
    if args.train_steps:
        cmd.append(f"train.steps={args.train_steps}")
    run(cmd, args.out / "logs" / f"train-{name}.log")
    return run_dir


def evaluate(args: argparse.Namespace, run_dir: Path, task: str, condition: str) -> dict:
    out = run_dir / f"eval-{task}-{condition}"
    if not (out / "result.json").exists():
        cmd = [sys.executable, str(HERE / "eval.py"), "--checkpoint", str(run_dir), "--task", task,
               "--episodes", str(args.eval_episodes), "--workers", str(args.workers), "--out", str(out),
               "--videos", "1", "--no-progress"]
        if condition == "viewpoint":
            cmd.append("--viewpoint")
        if condition == "world-frame":
            cmd.append("--world-frame")
        run(cmd, args.out / "logs" / f"eval-{run_dir.name}-{condition}.log")
    return json.loads((out / "result.json").read_text())


def table(results: dict[Cell, SuccessRate], args: argparse.Namespace) -> str:
    lines = [f"Success rate, % [95% Wilson interval] over {args.eval_episodes} seeded episodes "
             f"(preset `{args.preset}`{f', {args.train_steps} training steps' if args.train_steps else ''}).", ""]
    header = ["task", "demos"] + [f"{p} {c}" for c in CONDITIONS for p in args.policies]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for task in args.tasks:
        for demos in args.demos:
            row = [task, str(demos)]
            for c in CONDITIONS:
                for p in args.policies:
                    r = results.get(Cell(task, demos, p, c))
                    row.append("" if r is None else f"{100 * r.rate:.0f} [{100 * r.low:.0f}, {100 * r.high:.0f}]")
            lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def plot(results: dict[Cell, SuccessRate], args: argparse.Namespace, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups = [(t, d) for t in args.tasks for d in args.demos]
    series = [(p, c) for c in CONDITIONS for p in args.policies]
    width = 0.8 / len(series)
    fig, ax = plt.subplots(figsize=(max(6, 1.6 * len(groups)), 3.5))
    for k, (p, c) in enumerate(series):
        rates = [results.get(Cell(t, d, p, c)) for t, d in groups]
        x = np.arange(len(groups)) + (k - (len(series) - 1) / 2) * width
        y = [100 * r.rate if r else 0 for r in rates]
        err = np.array([[100 * (r.rate - r.low), 100 * (r.high - r.rate)] if r else [0, 0] for r in rates]).T
        ax.bar(x, y, width, yerr=err, capsize=2, label=f"{p} / {c}")
    ax.set_xticks(range(len(groups)), [f"{t}\n{d} demos" for t, d in groups], fontsize=8)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, ncol=len(CONDITIONS))
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    os.replace(tmp, path)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="cpu-small", choices=["cpu-small", "paper"])
    p.add_argument("--tasks", nargs="+", default=["Stack", "PickPlaceCan", "NutAssemblySquare"])
    p.add_argument("--demos", nargs="+", type=int, default=[10, 50])
    p.add_argument("--policies", nargs="+", default=["raven", "diffpo"], choices=["raven", "diffpo"])
    p.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=list(CONDITIONS))
    p.add_argument("--train-steps", type=int, default=None, help="training steps per run (default: the preset's)")
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/experiment"))
    args = p.parse_args(argv)

    results: dict[Cell, SuccessRate] = {}
    for task in args.tasks:
        datasets = {"nominal": collect(args, task, viewpoint=False)}
        if "viewpoint" in args.conditions:
            datasets["viewpoint"] = collect(args, task, viewpoint=True)
        for demos in args.demos:
            for policy in args.policies:
                runs = {"nominal": train(args, datasets["nominal"], demos, policy)}
                if "viewpoint" in args.conditions:
                    runs["viewpoint"] = train(args, datasets["viewpoint"], demos, policy)
                for condition in args.conditions:
                    run_dir = runs["viewpoint" if condition == "viewpoint" else "nominal"]
                    payload = evaluate(args, run_dir, task, condition)
                    outcomes = [e["success"] for e in payload["episodes"]]
                    results[Cell(task, demos, policy, condition)] = SuccessRate.from_outcomes(outcomes)
                    print(f"{task} {demos} demos {policy} {condition}: {results[Cell(task, demos, policy, condition)]}", flush=True)
        markdown = table(results, args)
        args.out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out / "results.md", markdown)
        atomic_write_text(args.out / "results.json", json.dumps(
            [{"task": c.task, "demos": c.demos, "policy": c.policy, "condition": c.condition, **r.to_dict()} for c, r in results.items()], indent=2))
        plot(results, args, args.out / "results.png")
    print(table(results, args))


if __name__ == "__main__":
    main()
