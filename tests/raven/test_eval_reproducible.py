"""A seeded evaluation is bit-reproducible whatever the number of workers (issue 18, case 10): the initial
state of a seeded episode, object sizes included, is a function of its seed alone."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("robosuite")

pytestmark = pytest.mark.sim
ROOT = Path(__file__).resolve().parents[2]

_PROBE = r"""
import json, sys
sys.path.insert(0, sys.argv[1])
from raven.sim.env import make
env = make("Lift", cameras=["agentview"], height=24, width=24, render=True)
for s in range(int(sys.argv[2])):
    env.reset(seed=7 + s)  # a different history in each process
obs = env.reset(seed=100004)
sim = env.sim
geoms = [i for i in range(sim.model.ngeom) if (sim.model.geom_id2name(i) or "").startswith("cube")]
print(json.dumps({"size": sim.model.geom_size[geoms].tolist(), "pos": sim.data.body_xpos[env.env.cube_body_id].tolist(),
                  "rgb": int(obs["cameras"]["agentview"]["rgb"].astype("int64").sum())}))
"""


@pytest.mark.slow
def test_the_initial_state_of_a_seeded_episode_is_a_function_of_its_seed():
    out = []
    for warm in (0, 2):
        run = subprocess.run([sys.executable, "-c", _PROBE, str(ROOT / "examples" / "raven"), str(warm)],
                             capture_output=True, text=True, timeout=500, check=True)
        out.append(json.loads(run.stdout.strip().splitlines()[-1]))
    assert out[0] == out[1]  # cube size, position and the rendered frame, bit for bit


def _tiny_checkpoint(tmp_path: Path) -> Path:
    import torch

    from raven.checkpoint import save_model
    from raven.config import preset
    from raven.model import RavenModel

    cfg = preset("cpu-small")
    cfg.model.cameras = ("agentview",)
    cfg.model.camera_models = ("pinhole",)
    cfg.model.robots = ("robot0",)
    cfg.model.gripper_dims = (2,)
    cfg.model.crop_size = 20
    cfg.model.feature_type = "4s+2v+2p"
    cfg.model.num_heads = 2
    cfg.model.backbone_widths = (8, 8, 8, 8)
    torch.manual_seed(0)
    ckpt = tmp_path / "ckpt"
    save_model(ckpt, RavenModel(cfg).state_dict(), cfg)
    return ckpt


def test_two_evaluations_with_different_worker_counts_agree_episode_for_episode(tmp_path):
    from raven.eval.rollout import EvalSettings, evaluate

    ckpt = _tiny_checkpoint(tmp_path)
    runs = []
    for workers in (1, 2):
        settings = EvalSettings(checkpoint=str(ckpt), task="Lift", episodes=2, max_steps=3, cameras=["agentview"],
                                height=24, width=24, workers=workers, world_frame=True)
        runs.append(evaluate(settings, progress=False))
    for a, b in zip(*runs):
        assert (a.seed, a.steps, a.success) == (b.seed, b.steps, b.success)
        assert a.extra["final_state_sha256"] == b.extra["final_state_sha256"]  # the whole MuJoCo state, bit for bit
