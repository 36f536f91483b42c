"""RAVEN vs the baselines (any registered policies, ``--policies``): nominal, viewpoint-perturbed and
world-frame-changed evaluations.

    python examples/raven/experiment.py                      # the cpu-small grid (a 2-core CPU, see below)
    python examples/raven/experiment.py --preset paper --train-steps 50000 --demos 10 50 100 \\
        --tasks Stack PickPlaceCan NutAssemblySquare TwoArmLift --eval-episodes 50 --jobs 1   # a GPU machine

For every task it collects scripted demonstrations (nominal cameras, and with the agent-view camera orbited at
every reset), trains every policy of ``--policies`` (default: RAVEN and Diffusion Policy) on the first N
demonstrations with the same budget, and evaluates

- ``nominal``:     nominal data, nominal evaluation;
- ``viewpoint``:   viewpoint-perturbed data and evaluation (the paper's Table 3), at ``--viewpoint-demos`` on
  ``--viewpoint-tasks``;
- ``world-frame``: the nominal policies evaluated with every observation and action expressed in a random
  world frame (an SE(3)-equivariant policy scores as in ``nominal``; a non-equivariant one need not).

Each step is a call of the same scripts a user runs (collect.py, train.py, eval.py), so every number in the
table can be reproduced one at a time; ``--jobs`` independent steps run at once (one thread each). Finished
steps are skipped when the command is run again, so an interrupted experiment resumes.
Outputs in ``--out``: ``results.md`` (success rates with 95% Wilson intervals, and how often the task's object
was lifted: the first stage of every task; then each training's held-out action error beside standing still),
``results.json`` (with each step's wall time) and ``results.png``.

The cpu-small default (3 tasks x 10/50 demonstrations x 2 policies, viewpoint on the first task at 50
demonstrations: 4 collections, 14 trainings of 600 steps at batch 16, 26 evaluations of 10 episodes) ran in
40 minutes on an idle 2-core CPU. At that budget the policies are far from trained (measured: no success, no
lift, no policy better than standing still on held-out data); it checks the whole protocol. Closed-loop
differences need more training: ``--tasks Stack --train-steps 4000 --batch-size 32 --eval-episodes 20``
(26 minutes per pair of trainings on 2 cores) separated the policies (docs/raven/evaluation.rst).

``--train-minutes M`` gives every training the same time instead of the same steps (``train.max_minutes``: each
stops when its M minutes are spent, its cosine decay reaching 0 then); the table says how many steps each one
reached. Steps still given (``--train-steps``, ``--policy-steps``) are then an upper bound.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import threading
import time
from collections import deque
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from raven.atomic import atomic_write_text  # noqa: E402
from raven.config import preset as preset_config  # noqa: E402
from raven.eval.stats import SuccessRate  # noqa: E402
from raven.run_identity import read_run_record  # noqa: E402
from raven.sim.tasks import eval_horizon, get_task  # noqa: E402

CONDITIONS = ("nominal", "viewpoint", "world-frame")


@dataclass(frozen=True)
class Cell:
    task: str
    demos: int
    policy: str
    condition: str


@dataclass(frozen=True)
class Training:
    task: str
    demos: int
    policy: str
    data: str  # "nominal" or "viewpoint"


@dataclass(frozen=True)
class HeldOut:
    """Final validation of a training (metres): the predicted executed steps and standing still."""

    error: float
    hold: float


def final_validation(run_dir: Path) -> HeldOut | None:
    """The last validation row of ``run_dir/metrics.csv`` (``None`` before the first validation)."""
    path = run_dir / "metrics.csv"
    if not path.exists():
        return None
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r.get("val_pos_error")]
    return HeldOut(float(rows[-1]["val_pos_error"]), float(rows[-1]["val_pos_error_hold"])) if rows else None


def trained_so_far(run_dir: Path) -> tuple[int, float] | None:
    """``(steps, minutes)`` a finished training reached (its ``run.json``); ``None`` before it finished."""
    record = read_run_record(run_dir)
    if record is None or record.get("status") != "finished":
        return None
    return int(record["step"]), float(record.get("train_seconds", 0.0)) / 60.0


@dataclass
class CellResult:
    success: SuccessRate
    lifted: SuccessRate


class Experiment:
    """The experiment's steps and their results; ``run`` schedules them over ``args.jobs`` threads."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        self.results: dict[Cell, CellResult] = {}
        self.heldout: dict[Training, HeldOut] = {}
        self.trained: dict[Training, tuple[int, float]] = {}  # steps and minutes each training reached
        self.timings: dict[str, float] = {}  # seconds per step, kept across resumed invocations
        previous = args.out / "results.json"
        if previous.exists():
            self.timings = {k: v for k, v in json.loads(previous.read_text()).get("seconds", {}).items() if k != "total"}
        self.lock = threading.Lock()
        self.steps = args.train_steps or preset_config(args.preset).train.steps
        self.policy_steps: dict[str, int] = dict(args.policy_steps)
        self.policy_overrides: dict[str, list[str]] = {}
        for policy, override in args.policy_set:
            self.policy_overrides.setdefault(policy, []).append(override)
        # several steps at once share the cores: one thread per training, the eval workers split
        self.threads = 1 if args.jobs > 1 else 0
        self.eval_workers = max(1, args.workers // args.jobs)

    def steps_of(self, policy: str) -> int:
        """Training steps of ``policy``: its ``--policy-steps`` entry, else ``--train-steps``."""
        return self.policy_steps.get(policy, self.steps)

    def viewpoint_tasks(self) -> list[str]:
        """The tasks that get viewpoint-perturbed data, trainings and evaluations (in ``--tasks`` order)."""
        a = self.args
        if "viewpoint" not in a.conditions or not a.viewpoint_demos:
            return []
        return [t for t in a.tasks if t in a.viewpoint_tasks]

    # -- steps ---------------------------------------------------------------------------------------
    def _run(self, name: str, cmd: list[str]) -> None:
        """Run one step, its output into ``logs/<name>.log``; a failure stops the experiment."""
        log = self.args.out / "logs" / f"{name}.log"
        log.parent.mkdir(parents=True, exist_ok=True)
        print("$", " ".join(cmd), flush=True)
        start = time.perf_counter()
        env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
        with open(log, "a") as f:
            proc = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
        if proc.returncode:
            raise RuntimeError(f"step {name} failed ({proc.returncode}); see {log}")
        with self.lock:
            # a resumed step only does what is left: its times add up
            self.timings[name] = round(self.timings.get(name, 0.0) + time.perf_counter() - start, 1)

    def collect(self, task: str, viewpoint: bool) -> Path:
        out = self.args.out / "data" / f"{task}{'-viewpoint' if viewpoint else ''}"
        episodes = max(self.args.viewpoint_demos if viewpoint else self.args.demos)
        cmd = [sys.executable, str(HERE / "collect.py"), "--task", task, "--episodes", str(episodes), "--out", str(out),
               "--workers", str(self.args.workers), "--seed", str(self.args.seed), "--no-progress",
               "--height", str(self.args.height), "--width", str(self.args.width)]
        if viewpoint:
            cmd.append("--viewpoint")
        if self.args.action_noise:
            cmd += ["--action-noise", self.args.action_noise]
        self._run(f"collect-{out.name}", cmd)
        return out

    def train(self, dataset: Path, job: Training) -> Path:
        demos, policy = job.demos, job.policy
        name = f"{policy}-{dataset.name}-{demos}demos"
        run_dir = self.args.out / "runs" / name
        if not self._finished(run_dir, policy):
            self._train(dataset, run_dir, demos, policy)
        heldout, reached = final_validation(run_dir), trained_so_far(run_dir)
        with self.lock:
            if heldout is not None:
                self.heldout[job] = heldout
            if reached is not None:
                self.trained[job] = reached
        return run_dir

    def _finished(self, run_dir: Path, policy: str) -> bool:
        """Whether the training at ``run_dir`` reached its steps or spent its ``--train-minutes``."""
        if (run_dir / "checkpoints" / f"step_{self.steps_of(policy):08d}").is_dir():
            return True
        reached = trained_so_far(run_dir)
        return bool(self.args.train_minutes) and reached is not None and reached[1] >= self.args.train_minutes

    def _train(self, dataset: Path, run_dir: Path, demos: int, policy: str) -> None:
        name = run_dir.name
        cmd = [sys.executable, str(HERE / "train.py"), "--dataset", str(dataset), "--preset", self.args.preset,
               "--policy", policy, f"data.max_episodes={demos}", f"train.run_name={name}",
               f"train.runs_dir={self.args.out / 'runs'}", f"train.steps={self.steps_of(policy)}", "train.progress=false",
               f"train.threads={self.threads}", f"train.seed={self.args.seed}"]
        if self.args.batch_size:
            cmd.append(f"train.batch_size={self.args.batch_size}")
        if self.args.train_minutes:
            cmd.append(f"train.max_minutes={self.args.train_minutes:g}")
        cmd += self.policy_overrides.get(policy, [])
        self._run(f"train-{name}", cmd)

    def eval_dir(self, run_dir: Path, cell: Cell) -> Path:
        """Where ``cell``'s evaluation of the training at ``run_dir`` goes: ``eval-{task}-{condition}``, and
        ``eval-{task}-{condition}-{N}-steps`` when ``--eval-max-steps`` sets the step limit ``N``, so that an
        evaluation at another limit never stands in for this one."""
        limit = eval_horizon(cell.task, self.args.eval_max_steps)
        name = f"eval-{cell.task}-{cell.condition}"
        return run_dir / (name if limit is None else f"{name}-{limit}-steps")

    def check_reused_eval(self, out: Path, cell: Cell) -> None:
        """Raise ``ValueError`` when the evaluation already at ``out`` was run with other settings than this
        invocation asks for (episodes, first seed, step limit, image size, perturbation); a resumed experiment
        reuses an evaluation only when it is the one it would run."""
        a = self.args
        settings = json.loads((out / "result.json").read_text()).get("settings", {})
        horizon = get_task(cell.task).horizon
        expected = {"episodes": a.eval_episodes, "base_seed": a.eval_seed,
                    "max_steps": eval_horizon(cell.task, a.eval_max_steps) or horizon, "height": a.height,
                    "width": a.width, "viewpoint": cell.condition == "viewpoint",
                    "world_frame": cell.condition == "world-frame"}
        recorded = {k: settings[k] for k in expected if k in settings}
        if "max_steps" in recorded:
            recorded["max_steps"] = recorded["max_steps"] or horizon
        differ = [f"{k}={recorded[k]!r} (asked for {expected[k]!r})" for k in recorded if recorded[k] != expected[k]]
        if differ:
            raise ValueError(f"{out / 'result.json'} was evaluated with {', '.join(differ)}: evaluate into another "
                             f"--out, or remove {out} to evaluate again")

    def evaluate(self, run_dir: Path, cell: Cell) -> None:
        out = self.eval_dir(run_dir, cell)
        if (out / "result.json").exists():
            self.check_reused_eval(out, cell)
        else:
            cmd = [sys.executable, str(HERE / "eval.py"), "--checkpoint", str(run_dir), "--task", cell.task,
                   "--episodes", str(self.args.eval_episodes), "--workers", str(self.eval_workers), "--out", str(out),
                   "--videos", str(self.args.videos), "--seed", str(self.args.eval_seed), "--no-progress",
                   "--height", str(self.args.height), "--width", str(self.args.width)]
            if self.args.eval_max_steps:
                cmd += ["--max-steps", str(self.args.eval_max_steps)]
            if cell.condition == "viewpoint":
                cmd.append("--viewpoint")
            if cell.condition == "world-frame":
                cmd.append("--world-frame")
            self._run(f"eval-{run_dir.name}-{cell.condition}", cmd)
        episodes = json.loads((out / "result.json").read_text())["episodes"]
        result = CellResult(SuccessRate.from_outcomes([e["success"] for e in episodes]),
                            SuccessRate.from_outcomes([e.get("lifted", e["success"]) for e in episodes]))
        with self.lock:
            self.results[cell] = result
            print(f"{cell.task} {cell.demos} demos {cell.policy} {cell.condition}: success {result.success}, "
                  f"lifted {result.lifted}", flush=True)
            self.write()

    # -- schedule ------------------------------------------------------------------------------------
    def run(self) -> None:
        a = self.args
        start = time.perf_counter()
        # collection first (it runs its own worker processes), then trainings; each finished training's
        # evaluations run before the trainings not yet started, so results arrive while the rest train
        datasets: dict[tuple[str, str], Path] = {}
        nominal_data = any(c != "viewpoint" for c in a.conditions)  # else only the viewpoint data is trained on
        for task in a.tasks:
            if nominal_data:
                datasets[task, "nominal"] = self.collect(task, viewpoint=False)
            if task in self.viewpoint_tasks():
                datasets[task, "viewpoint"] = self.collect(task, viewpoint=True)
        trainings: list[Training] = []
        for task in a.tasks:
            if (task, "nominal") in datasets:
                for demos in a.demos:
                    for policy in a.policies:
                        trainings.append(Training(task, demos, policy, "nominal"))
            if (task, "viewpoint") in datasets:
                for demos in a.viewpoint_demos:
                    for policy in a.policies:
                        trainings.append(Training(task, demos, policy, "viewpoint"))

        self._schedule(trainings, datasets)
        with self.lock:
            self.timings["total"] = round(time.perf_counter() - start, 1)
            self.write()
        print(self.table())

    def _schedule(self, trainings: list["Training"], datasets: dict[tuple[str, str], Path]) -> None:
        """Run ``trainings`` and their evaluations, ``args.jobs`` at a time.

        A free slot takes a pending evaluation before the next training: a finished training's cells are in
        ``results.json`` as soon as they are evaluated, not after every other training. At the first failed step
        nothing new starts, the running steps finish, and its exception is raised (its log names the cause).
        """
        a = self.args
        waiting_trainings = deque(trainings)
        waiting_evals: deque[tuple[Path, Cell]] = deque()
        running: dict[Future, Training | None] = {}  # a training's future -> its job; an evaluation's -> None
        with ThreadPoolExecutor(max_workers=a.jobs) as pool:
            while waiting_trainings or waiting_evals or running:
                while len(running) < a.jobs and (waiting_evals or waiting_trainings):
                    if waiting_evals:
                        running[pool.submit(self.evaluate, *waiting_evals.popleft())] = None
                    else:
                        job = waiting_trainings.popleft()
                        running[pool.submit(self.train, datasets[job.task, job.data], job)] = job
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    job = running.pop(future)
                    if future.exception() is not None:
                        waiting_trainings.clear()
                        waiting_evals.clear()
                        wait(running)
                        raise future.exception()
                    if job is not None:
                        conditions = ["viewpoint"] if job.data == "viewpoint" else [c for c in a.conditions if c != "viewpoint"]
                        waiting_evals.extend((future.result(), Cell(job.task, job.demos, job.policy, c)) for c in conditions)

    # -- outputs -------------------------------------------------------------------------------------
    def table(self) -> str:
        a = self.args
        limit = ""
        if a.eval_max_steps == "benchmark":
            limit = " of at most prior work's maximum episode length (`--max-steps benchmark`)"
        elif a.eval_max_steps is not None:
            limit = f" of at most {a.eval_max_steps} steps"
        lines = [
            f"Success rate, % [95% Wilson interval], and in parentheses how often the task's object was lifted (%), over "
            f"{a.eval_episodes} seeded episodes{limit}; preset `{a.preset}`, {self.budget()}"
            + (f"; viewpoint-perturbed data and evaluation at {', '.join(map(str, a.viewpoint_demos))} demonstrations"
               f" of {', '.join(self.viewpoint_tasks())}" if self.viewpoint_tasks() else "") + ".", ""]
        header = ["task", "demos"] + [f"{p} {c}" for c in a.conditions for p in a.policies]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for task in a.tasks:
            for demos in a.demos:
                row = [task, str(demos)]
                for c in a.conditions:
                    for p in a.policies:
                        r = self.results.get(Cell(task, demos, p, c))
                        row.append("–" if r is None else
                                   f"{100 * r.success.rate:.0f} [{100 * r.success.low:.0f}, {100 * r.success.high:.0f}] "
                                   f"({100 * r.lifted.rate:.0f})")
                lines.append("| " + " | ".join(row) + " |")
        lines += self.heldout_table()
        lines += self.trained_table()
        if "total" in self.timings:
            spent = {kind: sum(v for k, v in self.timings.items() if k.startswith(kind)) for kind in ("collect", "train", "eval")}
            lines += ["", f"Step times in minutes, summed over the {a.jobs} parallel jobs: collection {spent['collect'] / 60:.0f}, "
                          f"training {spent['train'] / 60:.0f}, evaluation {spent['eval'] / 60:.0f}; this invocation "
                          f"{self.timings['total'] / 60:.0f} min of wall time on {os.cpu_count()} cores."]
        return "\n".join(lines) + "\n"

    def budget(self) -> str:
        """The training budget in words: steps (and batch size, overrides) per policy."""
        a = self.args
        batch = f" at batch {a.batch_size}" if a.batch_size else ""
        if a.train_minutes:
            own = {p: [o.partition("=")[2] for o in self.policy_overrides.get(p, []) if o.startswith("train.batch_size=")]
                   for p in a.policies}
            at = [f"{p} at batch {own[p][-1]}" for p in a.policies if own[p]]
            return (f"{a.train_minutes:g} minutes of training per policy{batch}" + (f" ({', '.join(at)})" if at else "")
                    + " (steps reached: below)")
        if not self.policy_steps and not self.policy_overrides:
            return f"{self.steps} training steps{batch} per policy"
        parts = []
        for p in a.policies:
            extra = self.policy_overrides.get(p, [])
            own = [o.partition("=")[2] for o in extra if o.startswith("train.batch_size=")]
            rest = [o for o in extra if not o.startswith("train.batch_size=")]
            at = f" at batch {own[-1]}" if own else batch
            parts.append(f"{p} {self.steps_of(p)} steps{at}" + (f" ({', '.join(rest)})" if rest else ""))
        return "training: " + "; ".join(parts)

    def heldout_table(self) -> list[str]:
        """Markdown lines: each training's final held-out position error (cm) and standing still's."""
        a = self.args
        if not self.heldout:
            return []
        lines = ["", "Held-out action error at the end of training: mean distance (cm) between the predicted and the "
                     "demonstrated end-effector positions of the executed steps, on the validation episodes "
                     "(10% of the demonstrations, at least one); \"stand still\" predicts the current position.", "",
                 "| task | data | demos | " + " | ".join(a.policies) + " | stand still |",
                 "|" + "---|" * (len(a.policies) + 4)]
        for task in a.tasks:
            for data in ("nominal", "viewpoint"):
                for demos in sorted({j.demos for j in self.heldout if j.task == task and j.data == data}):
                    found = [self.heldout.get(Training(task, demos, p, data)) for p in a.policies]
                    hold = next(h.hold for h in found if h is not None)
                    cells = ["–" if h is None else f"{100 * h.error:.1f}" for h in found]
                    lines.append(f"| {task} | {data} | {demos} | " + " | ".join(cells) + f" | {100 * hold:.1f} |")
        return lines

    def trained_table(self) -> list[str]:
        """Markdown lines: the steps and minutes each training reached (with ``--train-minutes``)."""
        a = self.args
        if not a.train_minutes or not self.trained:
            return []
        lines = ["", f"Training steps each policy reached in its {a.train_minutes:g} minutes (minutes trained).", "",
                 "| task | data | demos | " + " | ".join(a.policies) + " |", "|" + "---|" * (len(a.policies) + 3)]
        for task in a.tasks:
            for data in ("nominal", "viewpoint"):
                for demos in sorted({j.demos for j in self.trained if j.task == task and j.data == data}):
                    found = [self.trained.get(Training(task, demos, p, data)) for p in a.policies]
                    cells = ["–" if t is None else f"{t[0]} ({t[1]:.1f})" for t in found]
                    lines.append(f"| {task} | {data} | {demos} | " + " | ".join(cells) + " |")
        return lines

    def write(self) -> None:
        """Write results.md, results.json and results.png (call with the lock held)."""
        out = self.args.out
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "results.md", self.table())
        rows = [{"task": c.task, "demos": c.demos, "policy": c.policy, "condition": c.condition,
                 **r.success.to_dict(), "lifted": r.lifted.to_dict()} for c, r in sorted(self.results.items(), key=lambda kv: str(kv[0]))]
        heldout = [{"task": j.task, "data": j.data, "demos": j.demos, "policy": j.policy, "pos_error": h.error,
                    "pos_error_hold": h.hold} for j, h in sorted(self.heldout.items(), key=lambda kv: str(kv[0]))]
        trained = [{"task": j.task, "data": j.data, "demos": j.demos, "policy": j.policy, "steps": t[0],
                    "minutes": round(t[1], 2)} for j, t in sorted(self.trained.items(), key=lambda kv: str(kv[0]))]
        atomic_write_text(out / "results.json", json.dumps({"args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(self.args).items()},
                                                            "results": rows, "heldout": heldout, "trained": trained,
                                                            "seconds": self.timings}, indent=2))
        plot(self.results, self.args, out / "results.png")


def plot(results: dict[Cell, CellResult], args: argparse.Namespace, path: Path) -> None:
    """Grouped bars: one group per (task, demos), one bar per (policy, condition); lifted rates as outlines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups = [(t, d) for t in args.tasks for d in args.demos]
    series = [(p, c) for c in args.conditions for p in args.policies]
    width = 0.8 / len(series)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    fig, ax = plt.subplots(figsize=(max(6, 1.8 * len(groups)), 3.8))
    for k, (p, c) in enumerate(series):
        rates = [results.get(Cell(t, d, p, c)) for t, d in groups]
        x = np.arange(len(groups)) + (k - (len(series) - 1) / 2) * width
        y = [100 * r.success.rate if r else 0 for r in rates]
        lifted = [100 * r.lifted.rate if r else 0 for r in rates]
        err = np.array([[100 * (r.success.rate - r.success.low), 100 * (r.success.high - r.success.rate)] if r else [0, 0]
                        for r in rates]).T.clip(min=0.0)
        color = colors[k % len(colors)]
        ax.bar(x, lifted, width, fill=False, edgecolor=color, linestyle=":", linewidth=1)
        ax.bar(x, y, width, yerr=err.tolist(), capsize=2, color=color, label=f"{p} / {c}")
    ax.set_xticks(range(len(groups)), [f"{t}\n{d} demos" for t, d in groups], fontsize=8)
    ax.set_ylabel("success rate (%)\n(dotted: object lifted)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, ncol=len(args.conditions))
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


def policy_value(kind: type, sep: str = "="):
    """An argparse type: ``POLICY<sep>VALUE`` parsed to ``(policy, kind(value))``, the policy registered."""

    def parse(text: str) -> tuple[str, object]:
        from raven.policies import available_policies

        policy, found, value = text.partition(sep)
        if not found or not value:
            raise argparse.ArgumentTypeError(f"expected POLICY{sep}VALUE, got {text!r}")
        if policy not in available_policies():
            raise argparse.ArgumentTypeError(f"expected a registered policy ({', '.join(available_policies())}), got {policy!r}")
        try:
            return policy, kind(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{policy}: expected {'an' if kind.__name__[0] in 'aeiou' else 'a'} {kind.__name__} value, got {value!r}") from None

    return parse


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line, checked and with the cpu-small defaults filled in."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="cpu-small", choices=["cpu-small", "paper"])
    p.add_argument("--tasks", nargs="+", default=["Stack", "PickPlaceCan", "NutAssemblySquare"])
    p.add_argument("--demos", nargs="+", type=int, default=[10, 50])
    p.add_argument("--viewpoint-demos", nargs="*", type=int, default=None,
                   help="demonstration counts of the viewpoint condition (default: the largest of --demos)")
    p.add_argument("--viewpoint-tasks", nargs="*", default=None,
                   help="tasks of the viewpoint condition (default: the first of --tasks for cpu-small, else all)")
    from raven.policies import available_policies

    p.add_argument("--policies", nargs="+", default=["raven", "diffpo"], choices=available_policies(),
                   help="registered policies to compare, each trained with the same steps (and batch size when given)")
    p.add_argument("--conditions", nargs="+", default=list(CONDITIONS), choices=list(CONDITIONS))
    p.add_argument("--train-steps", type=int, default=None, help="training steps per run (default: 600 for cpu-small, else the preset's)")
    p.add_argument("--train-minutes", type=float, default=None,
                   help="training minutes per run (train.max_minutes): the same time for every policy instead of the "
                        "same steps; steps given are then an upper bound")
    p.add_argument("--batch-size", type=int, default=None, help="training batch size (default: 16 for cpu-small, else the preset's)")
    p.add_argument("--policy-steps", nargs="*", type=policy_value(int), default=[], metavar="POLICY=STEPS",
                   help="training steps of one policy, instead of --train-steps (e.g. bc=6000: the same wall time "
                        "buys a cheaper policy more steps)")
    p.add_argument("--policy-set", nargs="*", type=policy_value(str, sep=":"), default=[], metavar="POLICY:KEY=VALUE",
                   help="a config override of one policy's trainings (e.g. raven:flow.samples_per_observation=8)")
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--eval-seed", type=int, default=100_000, help="first evaluation seed (unseen by the demonstrations)")
    p.add_argument("--eval-max-steps", default=None,
                   help="episode step limit: a number, or 'benchmark' (prior work's maximum episode length, "
                        "eval.py --max-steps; default: the task's horizon)")
    p.add_argument("--videos", type=int, default=1, help="rollout videos per evaluation")
    p.add_argument("--height", type=int, default=84,
                   help="camera image height of the collected demonstrations and the evaluations (pixels)")
    p.add_argument("--width", type=int, default=84, help="camera image width (pixels), as --height")
    p.add_argument("--action-noise", default=None, metavar="KEY=VALUE,...",
                   help="demonstrations with disturbed executed actions and the expert's recorded (DART; collect.py "
                        "--action-noise), e.g. pos_std=0.004,rot_std=0.03,correlation_steps=10")
    p.add_argument("--workers", type=int, default=2, help="worker processes of collection and evaluation")
    p.add_argument("--jobs", type=int, default=2, help="training and evaluation steps run at once")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/experiment"))
    args = p.parse_args(argv)
    if args.viewpoint_demos is None:
        args.viewpoint_demos = [max(args.demos)]
    if args.viewpoint_tasks is None:
        args.viewpoint_tasks = args.tasks[:1] if args.preset == "cpu-small" else list(args.tasks)
    unknown = sorted(set(args.viewpoint_tasks) - set(args.tasks))
    if unknown:
        p.error(f"--viewpoint-tasks: {unknown} are not in --tasks {args.tasks}")
    if args.train_minutes is not None and not (0 < args.train_minutes < float("inf")):
        p.error(f"--train-minutes: expected a positive number of minutes, got {args.train_minutes}")
    if args.train_minutes and not args.train_steps:  # the time decides; the steps only bound it
        args.train_steps = 1_000_000
    if args.preset == "cpu-small":  # the default grid's budget on a 2-core CPU: about 40 minutes in all
        args.train_steps = args.train_steps or 600
        args.batch_size = args.batch_size or 16
    unknown = sorted({p for p, _ in args.policy_steps + args.policy_set} - set(args.policies))
    if unknown:
        p.error(f"--policy-steps/--policy-set: {unknown} are not in --policies {args.policies}")
    if any(steps < 1 for _, steps in args.policy_steps):
        p.error("--policy-steps: expected at least 1 step per policy")
    if args.jobs < 1 or args.workers < 1:
        p.error("--jobs and --workers must be at least 1")
    if args.height < 1 or args.width < 1:
        p.error(f"--height/--width: expected positive image sizes in pixels, got {args.height} x {args.width}")
    if args.action_noise:
        from raven.sim.action_noise import parse_action_noise

        try:
            parse_action_noise(args.action_noise)
        except ValueError as exc:
            p.error(str(exc))
    if args.eval_max_steps is not None:
        try:
            eval_horizon(args.tasks[0], args.eval_max_steps)
        except ValueError as exc:
            p.error(f"--eval-max-steps: {exc}")
    return args


def main(argv: list[str] | None = None) -> None:
    Experiment(parse_args(argv)).run()


if __name__ == "__main__":
    from raven.cli import run_main

    run_main(main)
