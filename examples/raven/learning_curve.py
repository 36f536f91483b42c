"""Learning curve of a training run: closed-loop success of every checkpoint against wall-clock time.

    python examples/raven/train.py --dataset data/lift --preset cpu-small train.checkpoint_every=250 \\
        train.keep_checkpoints=100
    python examples/raven/learning_curve.py --run runs/cpu-small-lift --task Lift --episodes 20

Every checkpoint of the run (``checkpoints/step_*``) is evaluated on the same seeded episodes
(``eval.py``'s harness: seeds ``--seed`` .. ``--seed + episodes - 1``); the result of each goes to
``checkpoints/step_*/<out-name>/result.json``, so running the command again evaluates only the new
checkpoints (``--steps`` evaluates only the checkpoints of those steps: a long run's budget multiples, say).
The curve joins those results with the run's ``metrics.csv`` (training seconds at each
step, the held-out position error of the executed steps and that of standing still) and is written
as ``learning_curve.json`` and ``learning_curve.png`` beside ``metrics.csv``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from raven.atomic import atomic_write_bytes, atomic_write_text  # noqa: E402
from raven.checkpoint import list_checkpoints  # noqa: E402
from raven.eval.rollout import EvalSettings, evaluate  # noqa: E402
from raven.eval.stats import SuccessRate  # noqa: E402


def _metrics(run: Path) -> dict[int, dict[str, float]]:
    """``metrics.csv`` rows by step (floats; empty cells left out)."""
    path = run / "metrics.csv"
    if not path.is_file():
        return {}
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    return {int(float(r["step"])): {k: float(v) for k, v in r.items() if v not in ("", None)} for r in rows}


def select_checkpoints(checkpoints: list[Path], steps: list[int] | None) -> list[Path]:
    """The checkpoints ``step_*`` of ``steps`` (all when ``None``), in step order.

    Raises:
        SystemExit: a step has no checkpoint (naming the steps there are).
    """
    if steps is None:
        return list(checkpoints)
    by_step = {int(c.name.split("_")[1]): c for c in checkpoints}
    missing = sorted(set(steps) - set(by_step))
    if missing:
        raise SystemExit(f"--steps: no checkpoint of step(s) {missing}; the run has {sorted(by_step)}")
    return [by_step[s] for s in sorted(set(steps))]


def curve_points(run: Path, out_name: str) -> list[dict]:
    """One point per evaluated checkpoint: step, training seconds, success (Wilson interval), lifted rate,
    held-out errors (metres) when logged at that step."""
    metrics = _metrics(run)
    points = []
    for ckpt in list_checkpoints(run / "checkpoints"):
        result = ckpt / out_name / "result.json"
        if not result.is_file():
            continue
        data = json.loads(result.read_text())
        step = int(ckpt.name.split("_")[1])
        row = metrics.get(step, {})
        points.append({
            "step": step,
            "seconds": row.get("seconds"),
            "success_rate": data["success_rate"],
            "lifted_rate": data.get("lifted_rate"),
            "val_pos_error": row.get("val_pos_error"),
            "val_pos_error_hold": row.get("val_pos_error_hold"),
        })
    return points


def plot(points: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    minutes = [(p["seconds"] or 0.0) / 60 for p in points]
    rate = [100 * p["success_rate"]["rate"] for p in points]
    low = [100 * (p["success_rate"]["rate"] - p["success_rate"]["low"]) for p in points]
    high = [100 * (p["success_rate"]["high"] - p["success_rate"]["rate"]) for p in points]
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    ax.errorbar(minutes, rate, yerr=[low, high], fmt="o-", capsize=3, label="closed-loop success (95% Wilson)")
    ax.set_xlabel("training time (minutes)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    err = [(m, 100 * p["val_pos_error"]) for m, p in zip(minutes, points) if p["val_pos_error"] is not None]
    if err:
        ax2 = ax.twinx()
        ax2.plot(*zip(*err), "s--", color="tab:orange", ms=3, label="held-out position error (cm)")
        ax2.set_ylabel("held-out position error (cm)")
        ax2.set_ylim(bottom=0)
        ax2.legend(loc="center right")
    ax.legend(loc="lower right")
    ax.set_title(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def main(argv: list[str] | None = None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, type=Path, help="run directory (holds checkpoints/ and metrics.csv)")
    p.add_argument("--task", default="Lift")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=100_000, help="seed of episode 0")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="inference setting for every checkpoint (see eval.py --set)")
    p.add_argument("--steps", nargs="+", type=int, default=None, metavar="STEP",
                   help="evaluate only the checkpoints of these steps (default: every checkpoint)")
    p.add_argument("--out-name", default=None, help="result folder name in each checkpoint (default eval-<task>-<episodes>)")
    a = p.parse_args(argv)
    if not list_checkpoints(a.run / "checkpoints"):
        raise SystemExit(f"--run: no checkpoints under {a.run / 'checkpoints'}")
    out_name = a.out_name or f"eval-{a.task}-{a.episodes}" + "".join(f"-{o}" for o in a.overrides)
    for ckpt in select_checkpoints(list_checkpoints(a.run / "checkpoints"), a.steps):
        result = ckpt / out_name / "result.json"
        if result.is_file():
            continue
        settings = EvalSettings(checkpoint=str(ckpt), task=a.task, episodes=a.episodes, base_seed=a.seed,
                                workers=a.workers, overrides=tuple(a.overrides))
        outcomes = evaluate(settings, progress=False)
        rate = SuccessRate.from_outcomes([r.success for r in outcomes])
        lifted = SuccessRate.from_outcomes([r.lifted for r in outcomes])
        atomic_write_text(result, json.dumps({
            "settings": {"task": a.task, "episodes": a.episodes, "base_seed": a.seed, "overrides": a.overrides},
            "success_rate": rate.to_dict(), "lifted_rate": lifted.to_dict(),
            "episodes": [{"seed": r.seed, "success": r.success, "steps": r.steps} for r in outcomes],
        }, indent=2))
        print(f"{ckpt.name}: success {rate}, lifted {lifted}", flush=True)
    points = curve_points(a.run, out_name)
    atomic_write_text(a.run / "learning_curve.json", json.dumps({"task": a.task, "out_name": out_name, "points": points}, indent=2))
    plot(points, a.run / "learning_curve.png", f"{a.run.name} on {a.task} ({a.episodes} seeded episodes)")
    print(f"learning curve: {a.run / 'learning_curve.png'}")
    return points


if __name__ == "__main__":
    main()
