"""Per-task defaults for the simulated RAVEN tasks: robosuite name, arms, cameras, step limits.

``horizon`` is the step limit of an episode (collection and evaluation), about twice the longest scripted-expert
episode measured here (``expert_steps`` is the median over 20 seeded episodes at 20 Hz with a Panda; a UR5e takes
10-25% longer on Lift and Stack), so a policy slower than the expert still has time to finish.

``benchmark_horizon`` is the maximum episode length that prior work evaluates the task with (Diffusion Policy's
robomimic tasks, EquiDiffPo's MimicGen tasks: 400 steps at 20 Hz for Lift, Can, Square and Stack), which the RAVEN
paper adopts ("the same maximum episode length"): ``eval.py --max-steps benchmark`` evaluates with it. It is longer
than ``horizon``, which stays the default step limit of collection and evaluation here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

__all__ = ["TASKS", "TaskSpec", "eval_horizon", "get_task", "task_names"]


@dataclass(frozen=True)
class TaskSpec:
    """Defaults of one task.

    Attributes:
        name: the name used by RAVEN (the CLI's ``--task``).
        robosuite_name: environment name for ``robosuite.make``.
        num_robots: robots the task needs (1 or 2).
        cameras: default observed cameras.
        horizon: step limit of an episode.
        expert_steps: median episode length of the scripted expert (measured), for reference.
        benchmark_horizon: the maximum episode length of prior work's evaluation of the task, or ``None`` where
            prior work has none (TwoArmLift); :func:`eval_horizon` falls back to ``horizon`` then.
        env_kwargs: extra ``robosuite.make`` arguments.
        object_body: the robosuite environment -> name of the body of the object the task manipulates (the cube,
            cube A, the can, the nut, the pot); :meth:`raven.sim.env.RavenSimEnv.object_lifted` tracks its height.
        goal_body: the robosuite environment -> name of the body the object is to end up on (Stack: cube B;
            NutAssemblySquare: the square peg), ``None`` where the goal is no body (Lift, PickPlaceCan's bin region,
            TwoArmLift); :meth:`raven.sim.env.RavenSimEnv.object_goal_offset` measures the object's pose from it.
    """

    name: str
    robosuite_name: str
    num_robots: int
    cameras: tuple[str, ...]
    horizon: int
    expert_steps: int
    benchmark_horizon: int | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    object_body: Callable[[Any], str] | None = field(default=None, compare=False)
    goal_body: Callable[[Any], str] | None = field(default=None, compare=False)


_SINGLE = ("agentview", "robot0_eye_in_hand")
_TWO = ("agentview", "robot0_eye_in_hand", "robot1_eye_in_hand")

TASKS: dict[str, TaskSpec] = {
    spec.name: spec
    for spec in (
        TaskSpec("Lift", "Lift", 1, _SINGLE, horizon=120, expert_steps=41, benchmark_horizon=400,
                 object_body=lambda e: e.cube.root_body),
        TaskSpec("Stack", "Stack", 1, _SINGLE, horizon=200, expert_steps=85, benchmark_horizon=400,
                 object_body=lambda e: e.cubeA.root_body, goal_body=lambda e: e.cubeB.root_body),
        TaskSpec("PickPlaceCan", "PickPlaceCan", 1, _SINGLE, horizon=350, expert_steps=166, benchmark_horizon=400,
                 object_body=lambda e: e.objects[e.object_id].root_body),
        TaskSpec("NutAssemblySquare", "NutAssemblySquare", 1, _SINGLE, horizon=320, expert_steps=141,
                 benchmark_horizon=400,
                 object_body=lambda e: e.nuts[e.nut_id].root_body,
                 goal_body=lambda e: "peg1" if e.nut_id == 0 else "peg2"),
        TaskSpec("TwoArmLift", "TwoArmLift", 2, _TWO, horizon=150, expert_steps=62, object_body=lambda e: e.pot.root_body),
    )
}


def task_names() -> list[str]:
    """Names of the tasks with defaults (and scripted experts)."""
    return list(TASKS)


def get_task(name: str) -> TaskSpec:
    """The :class:`TaskSpec` of a task name."""
    if not isinstance(name, str):
        raise TypeError(f"task must be a str, got {type(name).__name__}")
    if name not in TASKS:
        raise ValueError(f"task must be one of {task_names()}, got {name!r}")
    return TASKS[name]


def eval_horizon(task: str, max_steps: int | str | None) -> int | None:
    """The step limit of an evaluation episode from ``eval.py --max-steps``.

    Args:
        task: the task's name.
        max_steps: a positive int (itself), ``"benchmark"`` (the task's ``benchmark_horizon``, or its
            ``horizon`` where prior work has none), or ``None`` (``None``: the task's ``horizon``, applied by the
            environment).

    Returns:
        The step limit, or ``None`` for the task's default.
    """
    if max_steps is None:
        return None
    if max_steps == "benchmark":
        spec = get_task(task)
        return spec.benchmark_horizon or spec.horizon
    steps = int(max_steps) if isinstance(max_steps, str) and max_steps.isdigit() else max_steps
    if isinstance(steps, bool) or not isinstance(steps, int) or steps <= 0:
        raise ValueError(f"max_steps must be a positive int or 'benchmark', got {max_steps!r}")
    return steps
