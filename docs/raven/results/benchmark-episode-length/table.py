"""The committed policies at prior work's maximum episode length (``python table.py`` writes table.md).

Each pair is one checkpoint evaluated on the same 50 seeded episodes twice: at the task's own step limit (the
committed cell, in its result directory) and at the benchmark's 400 steps (here). Episodes and the policy's noise
are seeded alike, so an episode that succeeds within the shorter limit must succeed at the same step in the longer
run: the table checks that ("agree"), then gives the rate at 400 steps. A second table pairs RAVEN with each
baseline episode by episode (the exact McNemar test) at both limits.
"""

import json
from pathlib import Path
import sys

HERE = Path(__file__).resolve().parent
RESULTS = HERE.parent
sys.path.insert(0, str(RESULTS.parents[2] / "examples" / "raven"))

from raven.eval.stats import PairedComparison, SuccessRate  # noqa: E402
from raven.sim.tasks import get_task  # noqa: E402

# (task, condition, policy, the committed evaluation at the task's step limit, the one at 400 steps)
PAIRS = [
    ("Stack", "nominal", "raven", "stack-45min/raven-Stack-50demos/eval-Stack-nominal.json"),
    ("Stack", "nominal", "diffpo", "diffpo-stack-curve-3x/diffpo-Stack-1x/eval-Stack-nominal.json"),
    ("Stack", "nominal", "bc", "stack-45min/bc-Stack-50demos/eval-Stack-nominal.json"),
    ("Stack", "world-frame", "raven", "stack-45min/raven-Stack-50demos/eval-Stack-world-frame.json"),
    ("Stack", "viewpoint", "raven", "stack-viewpoint-50demos/raven-Stack-viewpoint-50demos/eval-Stack-viewpoint.json"),
    ("Stack", "viewpoint", "bc", "stack-viewpoint-50demos/bc-Stack-viewpoint-50demos/eval-Stack-viewpoint.json"),
    ("Stack", "viewpoint", "diffpo",
     "diffpo-stack-viewpoint-45min/diffpo-Stack-viewpoint-50demos/eval-Stack-viewpoint.json"),
    ("PickPlaceCan", "nominal", "raven", "pickplacecan-50demos/raven-PickPlaceCan-50demos/eval-PickPlaceCan-nominal.json"),
    ("PickPlaceCan", "nominal", "diffpo", "diffpo-pickplacecan-45min/diffpo-PickPlaceCan-50demos/eval-PickPlaceCan-nominal.json"),
    # the baseline's earlier PickPlaceCan run, 6000 steps (0.71 of the budget)
    ("PickPlaceCan", "nominal", "diffpo-6000steps",
     "diffpo-stack-pickplacecan-50demos/diffpo-PickPlaceCan-50demos/eval-PickPlaceCan-nominal.json"),
    ("NutAssemblySquare", "nominal", "raven",
     "nutassemblysquare-50demos/raven-NutAssemblySquare-50demos/eval-NutAssemblySquare-nominal.json"),
    ("NutAssemblySquare", "nominal", "diffpo",
     "diffpo-twoarmlift-square-45min/diffpo-NutAssemblySquare-50demos/eval-NutAssemblySquare-nominal.json"),
    # the Diffusion Policy baseline's 3-budget run (diffpo-stack-curve-3x) at two and three budgets
    ("Stack", "nominal", "diffpo-3x-step16800", "diffpo-stack-curve-3x/diffpo-Stack-3x/eval-step_00016800.json"),
    ("Stack", "nominal", "diffpo-3x-step25200", "diffpo-stack-curve-3x/diffpo-Stack-3x/eval-step_00025200.json"),
]


def percent(rate: SuccessRate) -> str:
    return f"{100 * rate.rate:.0f}% [{100 * rate.low:.0f}, {100 * rate.high:.0f}]"


def main() -> None:
    lines = ["| task | condition | policy | at the task's limit (committed) | within it, in the 400-step run | agree "
             "| at 400 steps | lifted at 400 |", "|---|---|---|---|---|---|---|---|"]
    for task, condition, policy, committed in PAIRS:
        longer = HERE / f"{policy}-{task}-{condition}-400steps.json"
        if not longer.exists():
            continue
        short = json.loads((RESULTS / committed).read_text())
        long = json.loads(longer.read_text())
        limit = short["settings"].get("max_steps") or get_task(task).horizon
        assert long["settings"]["max_steps"] == 400, longer
        by_seed = {e["seed"]: e for e in long["episodes"]}
        within = [by_seed[e["seed"]]["success"] and by_seed[e["seed"]]["steps"] <= limit for e in short["episodes"]]
        agree = sum(w == e["success"] for w, e in zip(within, short["episodes"]))
        lines.append(f"| {task} | {condition} | {policy} | "
                     f"{percent(SuccessRate.from_outcomes([e['success'] for e in short['episodes']]))} ({limit} steps) | "
                     f"{percent(SuccessRate.from_outcomes(within))} | {agree} of {len(within)} | "
                     f"**{percent(SuccessRate.from_outcomes([e['success'] for e in long['episodes']]))}** | "
                     f"{percent(SuccessRate.from_outcomes([e['lifted'] for e in long['episodes']]))} |")
    lines += ["", "| task | condition | RAVEN against | within the task's limit | at 400 steps |", "|---|---|---|---|---|"]
    for task, condition, policy, _ in PAIRS:
        ours, theirs = (HERE / f"{p}-{task}-{condition}-400steps.json" for p in ("raven", policy))
        if policy == "raven" or not (ours.exists() and theirs.exists()):
            continue
        limit = get_task(task).horizon
        a, b = (sorted(json.loads(f.read_text())["episodes"], key=lambda e: e["seed"]) for f in (ours, theirs))
        assert [e["seed"] for e in a] == [e["seed"] for e in b]
        short = PairedComparison.from_outcomes(*([e["success"] and e["steps"] <= limit for e in x] for x in (a, b)))
        full = PairedComparison.from_outcomes(*([e["success"] for e in x] for x in (a, b)))
        lines.append(f"| {task} | {condition} | {policy} | {short.only_a} : {short.only_b}, p = {short.p_value:.2g} | "
                     f"{full.only_a} : {full.only_b}, p = {full.p_value:.2g} |")
    (HERE / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
