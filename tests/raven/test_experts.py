"""Scripted experts: each succeeds in at least 90% of 10 seeded episodes (no rendering).

Measured here (2 shared CPU cores): about 5 s (Lift) to 20 s (NutAssemblySquare, TwoArmLift) per task for 10 episodes.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("robosuite")

from raven.sim.env import make  # noqa: E402
from raven.sim.experts import EXPERTS, make_expert, run_episode  # noqa: E402
from raven.sim.tasks import get_task, task_names  # noqa: E402

SEEDS = range(1000, 1010)  # not the seeds the experts were developed on (0-20, 100-120)


@pytest.mark.slow
@pytest.mark.parametrize(
    "task,robots",
    [
        ("Lift", "Panda"),
        ("Stack", "Panda"),
        ("PickPlaceCan", "Panda"),
        ("NutAssemblySquare", "Panda"),
        ("TwoArmLift", "Panda"),
        ("Lift", "UR5e"),
    ],
)
def test_expert_success_rate(task, robots):
    env = make(task, robots=robots, render=False)
    try:
        results = [run_episode(env, seed) for seed in SEEDS]
    finally:
        env.close()
    successes = [r.success for r in results]
    failed = [r.seed for r in results if not r.success]
    assert np.mean(successes) >= 0.9, f"{task}/{robots}: failed seeds {failed}"
    # episodes end at the first success, well within the task's step limit
    lengths = [r.steps for r in results if r.success]
    assert max(lengths) < get_task(task).horizon


def test_every_task_has_an_expert():
    assert set(task_names()) == set(EXPERTS)


def test_expert_actions_follow_the_contract_and_are_smooth():
    env = make("Lift", render=False)
    try:
        env.reset(seed=3)
        expert = make_expert(env, seed=3)
        expert.reset(seed=3)
        prev = None
        for _ in range(30):
            action = expert.act()
            a = action["robot0"]
            assert set(a) == {"target_pos", "target_quat_wxyz", "gripper"}
            assert a["target_pos"].shape == (3,) and a["target_quat_wxyz"].shape == (4,) and a["gripper"].shape == (1,)
            assert np.linalg.norm(a["target_quat_wxyz"]) == pytest.approx(1.0) and a["target_quat_wxyz"][0] >= 0
            assert a["gripper"][0] in (-1.0, 1.0)
            if prev is not None:  # bounded setpoint speed (<= 0.022 m per step)
                assert np.linalg.norm(a["target_pos"] - prev) <= 0.0221
            prev = a["target_pos"]
            env.step(action)
    finally:
        env.close()


def test_run_episode_records_steps():
    env = make("Lift", render=False)
    try:
        pairs = []
        result = run_episode(env, 7, record=True, on_step=lambda o, a: pairs.append((o, a)))
        assert result.success
        assert len(result.actions) == result.steps == len(pairs)
        assert len(result.observations) == result.steps + 1
        assert pairs[0][0] is result.observations[0]
        with pytest.raises(TypeError, match="seed"):
            run_episode(env, 1.5)
    finally:
        env.close()


def test_make_expert_rejects_other_tasks():
    with pytest.raises(TypeError, match="env"):
        make_expert("Lift")
    env = make("Lift", render=False)
    try:
        with pytest.raises(ValueError, match="env"):
            EXPERTS["Stack"](env)
    finally:
        env.close()


def test_run_episode_with_action_noise_executes_a_disturbed_copy_and_records_the_experts_action(monkeypatch):
    from raven.sim.action_noise import ActionNoise

    env = make("Lift", render=False)
    try:
        executed, recorded = [], []
        step = env.step

        def spy(action, *args, **kwargs):
            executed.append(action)
            return step(action, *args, **kwargs)

        monkeypatch.setattr(env, "step", spy)
        noise = ActionNoise(pos_std=0.004, rot_std=0.03, correlation_steps=10)
        result = run_episode(env, 7, on_step=lambda o, a: recorded.append(a), action_noise=noise)
        assert result.success  # 4 mm of disturbance: the closed-loop expert still lifts the cube
        assert len(executed) == len(recorded) == result.steps
        offsets = np.array([e["robot0"]["target_pos"] - r["robot0"]["target_pos"] for e, r in zip(executed, recorded)])
        assert 0.002 < np.std(offsets) < 0.008  # the disturbance: about 4 mm per axis
        for e, r in zip(executed, recorded):  # the gripper command is never disturbed
            np.testing.assert_array_equal(e["robot0"]["gripper"], r["robot0"]["gripper"])
        # the recorded actions are the expert's: its first action, from the same reset, is the undisturbed run's
        clean = []
        monkeypatch.setattr(env, "step", step)
        run_episode(env, 7, max_steps=1, on_step=lambda o, a: clean.append(a))
        np.testing.assert_array_equal(clean[0]["robot0"]["target_pos"], recorded[0]["robot0"]["target_pos"])
        # ... and later ones follow the disturbed state (the expert is closed-loop), so they differ from it
        again = []
        run_episode(env, 7, on_step=lambda o, a: again.append(a))
        n = min(len(again), len(recorded))
        assert max(np.linalg.norm(a["robot0"]["target_pos"] - r["robot0"]["target_pos"])
                   for a, r in zip(again[:n], recorded[:n])) > 1e-4
    finally:
        env.close()


class _ConstantDisturbance:
    """A fixed offset of every executed target (default 2.5 cm along x, beyond the first waypoint's 1 cm
    position tolerance)."""

    def __init__(self, dx: float = 0.025) -> None:
        self.dpos = np.array([dx, 0.0, 0.0])

    def offset(self, arm):
        return self.dpos.copy(), np.eye(3)

    def perturb(self, action):
        return {arm: {**a, "target_pos": a["target_pos"] + self.dpos} for arm, a in action.items()}


def _first_phase_steps(env, seed, disturbance, aware):
    """Steps the Lift expert spends in its first phase ("above" the cube, up to 80 steps) while the environment
    executes ``disturbance``'s targets; the expert is told of the disturbance only if ``aware``."""
    env.reset(seed=seed)
    expert = make_expert(env, seed=seed)
    expert.reset(seed=seed)
    expert.disturbance = disturbance if aware else None
    first, steps = expert.phase_name, 0
    while expert.phase_name == first:
        env.step(disturbance.perturb(expert.act()))
        steps += 1
    return steps


def test_a_disturbed_arm_arrives_when_it_settles_on_its_target_as_executed():
    """DART: with the disturbance known (``Expert.disturbance``, set by ``run_episode``), a waypoint is reached when
    the arm settles on its disturbed target, about when it would without the disturbance; unaware, the expert waits
    at a waypoint it cannot reach within tolerance until the phase's ``max_steps``."""
    env = make("Lift", render=False)
    try:
        clean = _first_phase_steps(env, 3, _ConstantDisturbance(0.0), aware=False)
        aware = _first_phase_steps(env, 3, _ConstantDisturbance(), aware=True)
        unaware = _first_phase_steps(env, 3, _ConstantDisturbance(), aware=False)
    finally:
        env.close()
    assert clean < 40
    assert unaware == 80  # 2.5 cm from its goal at best: it times out
    assert abs(aware - clean) <= 5, (aware, clean)


def test_run_episode_tells_the_expert_of_its_disturbance_and_forgets_it_after():
    from raven.sim.action_noise import ActionNoise, ActionNoiseProcess

    env = make("Lift", render=False)
    try:
        expert = make_expert(env, seed=5)
        run_episode(env, 5, max_steps=3, expert=expert, action_noise=ActionNoise(pos_std=0.004))
        assert isinstance(expert.disturbance, ActionNoiseProcess)
        run_episode(env, 5, max_steps=3, expert=expert)
        assert expert.disturbance is None
    finally:
        env.close()
