"""robosuite's own demonstration files import (issue 18, cases 4 and 5): the ``collect_human_demonstrations.py``
layout (``env`` and ``env_info`` attributes, ``model_file`` per demo), an option to replay on the current model
when the stored XML no longer loads, no duplicate on a second run, and no empty dataset after a failure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("robosuite")
h5py = pytest.importorskip("h5py")

from raven.data import EpisodeDataset  # noqa: E402
from raven.data.robomimic_import import import_robomimic  # noqa: E402

pytestmark = pytest.mark.sim
STEPS = 5


def write_native_demo_file(path: Path, num_demos: int = 1) -> None:
    """What robosuite's ``collect_human_demonstrations.py`` writes (its ``gather_demonstrations_as_hdf5``)."""
    import robosuite
    import robosuite as suite
    from robosuite.controllers import load_composite_controller_config

    controller = load_composite_controller_config(controller="BASIC", robot="Panda")
    config = {"env_name": "Lift", "robots": "Panda", "controller_configs": controller}
    env = suite.make(**config, has_renderer=False, has_offscreen_renderer=False, use_camera_obs=False,
                     ignore_done=True, control_freq=20)
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        grp = f.create_group("data")
        for i in range(num_demos):
            env.reset()
            xml = env.sim.model.get_xml()
            states, actions = [], []
            for _ in range(STEPS):
                states.append(np.array(env.sim.get_state().flatten()))
                a = np.concatenate([rng.uniform(-0.5, 0.5, 6), [-1.0]])
                actions.append(a)
                env.step(a)
            ep = grp.create_group(f"demo_{i + 1}")
            ep.attrs["model_file"] = xml
            ep.create_dataset("states", data=np.array(states))
            ep.create_dataset("actions", data=np.array(actions))
        grp.attrs["date"] = "2026-12-17"
        grp.attrs["time"] = "06:00:00"
        grp.attrs["repository_version"] = robosuite.__version__
        grp.attrs["env"] = "Lift"
        grp.attrs["env_info"] = json.dumps(config)
    env.close()


def test_robosuite_native_demos_import_once_and_replay_on_the_current_model(tmp_path):
    src = tmp_path / "demo.hdf5"
    write_native_demo_file(src)
    out = tmp_path / "ds"
    kw = dict(cameras=["agentview"], height=24, width=24, progress=False)
    summary = import_robomimic(src, out, **kw)
    assert summary["skipped"] == [] and len(summary["episodes"]) == 1
    assert EpisodeDataset(out).num_steps(0) == STEPS
    again = import_robomimic(src, out, **kw)  # the same input twice: nothing duplicated
    assert again["skipped"] == ["demo_1"] and len(EpisodeDataset(out)) == 1

    # a file recorded with an older robosuite: its XML names a mesh that no longer exists
    old = tmp_path / "old.hdf5"
    with h5py.File(src, "r") as a, h5py.File(old, "w") as b:
        a.copy("data", b)
        xml = b["data/demo_1"].attrs["model_file"]
        b["data/demo_1"].attrs["model_file"] = xml.replace(".stl", "_removed_in_1_5.stl", 1).replace(".obj", "_gone.obj", 1)
    fresh = tmp_path / "old_ds"
    with pytest.raises(ValueError, match=r"stored scene XML \(model_file\) does not load.*--current-model"):
        import_robomimic(old, fresh, **kw)
    assert not fresh.exists()  # no empty dataset left behind
    summary = import_robomimic(old, fresh, use_current_model=True, **kw)
    assert len(summary["episodes"]) == 1 and EpisodeDataset(fresh).num_steps(0) == STEPS
