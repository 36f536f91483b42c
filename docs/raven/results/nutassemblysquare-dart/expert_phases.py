"""The NutAssemblySquare expert's phases, seed by seed: how many steps each phase took (no rendering).

Usage: ``PYTHONPATH=examples/raven python expert_phases.py FIRST_SEED END_SEED [POS_STD ROT_STD]``; with the two
standard deviations the executed actions are disturbed as ``collect.py --action-noise
pos_std=POS_STD,rot_std=ROT_STD,correlation_steps=10`` does. One line per seed: the seed, success, steps, then
``phase:steps`` for each phase in the order the expert ran them (a repeated ``above`` is a grasp started over).
"""

import sys

from raven.sim.action_noise import ActionNoise
from raven.sim.env import make
from raven.sim.experts import make_expert, run_episode


def main() -> None:
    first, end = int(sys.argv[1]), int(sys.argv[2])
    noise = None
    if len(sys.argv) > 3:
        noise = ActionNoise(pos_std=float(sys.argv[3]), rot_std=float(sys.argv[4]), correlation_steps=10)
    env = make("NutAssemblySquare", render=False)
    for seed in range(first, end):
        expert = make_expert(env, seed=seed)
        names: list[str] = []
        result = run_episode(env, seed, expert=expert, on_step=lambda o, a: names.append(expert.phase_name),
                             action_noise=noise)
        runs: list[list] = []
        for name in names:
            if runs and runs[-1][0] == name:
                runs[-1][1] += 1
            else:
                runs.append([name, 1])
        print(seed, result.success, result.steps, " ".join(f"{n}:{c}" for n, c in runs), flush=True)
    env.close()


if __name__ == "__main__":
    main()
