# The simulator-frame targets (m) and quaternions executed in the nominal and the moved-world-frame rollout of one
# seed, step by step: the first chunk agrees to float32 round-off, then the closed loop (rendered frames) amplifies it.
# Run with PYTHONPATH=examples/raven MUJOCO_GL=egl:
#   python world_frame_divergence.py CHECKPOINT SEED [TASK [MAX_STEPS]]   (TASK: NutAssemblySquare, MAX_STEPS: its horizon)
"""Where do the nominal and moved-world-frame rollouts of one seed part? Executed (simulator-frame) actions per step."""
import sys

import numpy as np
import torch

from raven.eval.rollout import EvalSettings, load_policy_from_checkpoint, make_eval_env, policy_cameras, run_episode
from raven.sim.tasks import get_task
from raven.sim.world_frame import WorldFrameWrapper

ckpt, seed = sys.argv[1], int(sys.argv[2])
task = sys.argv[3] if len(sys.argv) > 3 else "NutAssemblySquare"
max_steps = int(sys.argv[4]) if len(sys.argv) > 4 else get_task(task).horizon
torch.set_num_threads(1)
policy = load_policy_from_checkpoint(ckpt)
settings = EvalSettings(checkpoint=ckpt, task=task)
cams = policy_cameras(policy)
logs = {}
for name in ["nominal", "world"]:
    env = make_eval_env(settings, cams)
    rec = []
    base_step = env.step

    def step(action, _b=base_step, _r=rec, **kw):
        _r.append(np.concatenate([np.r_[a["target_pos"], a["target_quat_wxyz"], np.ravel(a["gripper"])]
                                  for a in action.values()]))
        return _b(action, **kw)

    env.step = step
    e = WorldFrameWrapper(env, rng=np.random.default_rng(0)) if name == "world" else env
    r = run_episode(e, policy, seed, max_steps)
    logs[name] = np.array(rec)
    print(name, r.success, r.steps, flush=True)
    env.close()
a, b = logs["nominal"], logs["world"]
n = min(len(a), len(b))
d = np.abs(a[:n] - b[:n]).max(axis=1)
for thr in [1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2]:
    idx = np.nonzero(d > thr)[0]
    print(f"first step with |diff| > {thr:g}: {idx[0] if len(idx) else None}")
print("diff at steps 0..16:", np.array2string(d[:17], precision=2))
print("max diff first 8 steps (one chunk):", d[:8].max())
