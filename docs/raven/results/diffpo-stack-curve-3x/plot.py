"""The Diffusion Policy baseline's Stack learning curve against the training budget (``python plot.py`` writes
curve.png): closed-loop success of the 3x-budget run's checkpoints, the held-out position error, and RAVEN's
and the floor's results at one budget (``../stack-45min``) for reference."""

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
BUDGET_STEPS = 8400  # 45 minutes of the baseline's training at 0.32 s per step (one thread, two jobs at once)

run = HERE / "diffpo-Stack-3x"
points = json.loads((run / "learning_curve.json").read_text())["points"]
x = [p["step"] / BUDGET_STEPS for p in points]
rate = [100 * p["success_rate"]["rate"] for p in points]
err = [[100 * (p["success_rate"]["rate"] - p["success_rate"]["low"]) for p in points],
       [100 * (p["success_rate"]["high"] - p["success_rate"]["rate"]) for p in points]]
nominal = {r["policy"]: r for r in json.loads((HERE.parent / "stack-45min" / "results.json").read_text())["results"]
           if r["condition"] == "nominal"}
heldout = {h["policy"]: h for h in json.loads((HERE.parent / "stack-45min" / "results.json").read_text())["heldout"]}


def interval(rate: dict) -> list[list[float]]:
    return [[100 * (rate["rate"] - rate["low"])], [100 * (rate["high"] - rate["rate"])]]


fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
ax.errorbar(x, rate, yerr=err, fmt="o-", capsize=3, label="Diffusion Policy, one 3x-budget run (95% Wilson)")
ax.plot(x, [100 * p["lifted_rate"]["rate"] for p in points], "o:", color="tab:blue", alpha=0.5, label="  (cube lifted)")
for path, steps, marker, label in [
    (HERE / "diffpo-Stack-1x" / "eval-Stack-nominal.json", 8400, "s", "Diffusion Policy, its own 1x run (8400 steps)"),
    (HERE.parent / "diffpo-stack-pickplacecan-50demos" / "diffpo-Stack-50demos" / "eval-Stack-nominal.json", 6000, "^",
     "Diffusion Policy, its own 6000-step run"),
]:
    if path.exists():
        s = json.loads(path.read_text())["success_rate"]
        ax.errorbar([steps / BUDGET_STEPS], [100 * s["rate"]], yerr=interval(s), fmt=marker, capsize=3, label=label)
ax.axhline(100 * nominal["raven"]["rate"], color="tab:green", ls="--",
           label=f"RAVEN at 1 budget (46 min): {100 * nominal['raven']['rate']:.0f}%")
ax.axhline(100 * nominal["bc"]["rate"], color="tab:red", ls=":", label=f"bc floor at 1 budget: {100 * nominal['bc']['rate']:.0f}%")
ax.set(xlabel="training budget (1 = 45 min on one thread, 8400 steps at batch 32)",
       ylabel="Stack success, 50 seeded episodes (%)", ylim=(-2, 102), xlim=(0, 3.2))
with open(run / "metrics.csv", newline="") as f:
    rows = [r for r in csv.DictReader(f) if r.get("val_pos_error")]
ax2.plot([int(r["step"]) / BUDGET_STEPS for r in rows], [100 * float(r["val_pos_error"]) for r in rows], "-",
         label="Diffusion Policy, 3x-budget run")
ax2.axhline(100 * heldout["raven"]["pos_error"], color="tab:green", ls="--", label="RAVEN at 1 budget")
ax2.axhline(100 * heldout["raven"]["pos_error_hold"], color="gray", ls=":", label="standing still")
ax2.set(xlabel="training budget", ylabel="held-out position error of the executed steps (cm)", ylim=(0, None))
for a in (ax, ax2):
    a.grid(alpha=0.3)
    a.legend(fontsize=7, loc="best")
fig.tight_layout()
fig.savefig(HERE / "curve.png")
