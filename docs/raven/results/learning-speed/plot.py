"""Success against training step for every run of this folder (``python plot.py`` writes curves.png)."""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
LABELS = {
    "t1k1": "1 obs. step",
    "t1k4": "+ 4 flow draws",
    "t1k8": "+ 8 flow draws",
    "t1k4lr2": "4 draws, lr 2e-3",
    "s2k4lr2": "4 draws, lr 2e-3, strides 2221 (preset)",
    "s2k8lr2": "8 draws, lr 2e-3, strides 2221",
}
fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4), dpi=100)
for run, label in LABELS.items():
    points = json.loads((HERE / run / "learning_curve.json").read_text())["points"]
    steps = [p["step"] for p in points]
    ax.plot(steps, [100 * p["success_rate"]["rate"] for p in points], "o-", label=label)
    err = [(p["step"], 100 * p["val_pos_error"]) for p in points if p["val_pos_error"] is not None]
    ax2.plot(*zip(*err), "o-", label=label)
ax.axhline(46, color="gray", ls=":", label="before, 2000 steps (23/50)")
ax.set(xlabel="training step (batch 32)", ylabel="Lift success, 20 seeded episodes (%)", ylim=(-2, 102))
ax2.set(xlabel="training step (batch 32)", ylabel="held-out position error (cm)", ylim=(0, None))
for a in (ax, ax2):
    a.grid(alpha=0.3)
ax.legend(fontsize=8, loc="lower right")
fig.tight_layout()
fig.savefig(HERE / "curves.png")
