"""robomimic / MimicGen import: a small file in robomimic's layout, generated here, converted and checked.

The file is written the way robomimic's ``EnvRobosuite`` / ``dataset_states_to_obs.py`` write theirs:
``data.attrs["env_args"]`` (JSON of env_name, env_version, type, env_kwargs), per demo ``states`` (flattened
MuJoCo state *before* each action), ``actions`` (OSC delta commands), ``obs/`` (images flipped to top-first,
``robot0_eef_pos``, ``robot0_eef_quat`` xyzw, ``robot0_gripper_qpos``), ``attrs["model_file"]`` (scene XML)
and ``attrs["num_samples"]``; ``mask/train``/``mask/valid`` filter keys.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("robosuite")
h5py = pytest.importorskip("h5py")

from raven.data import EpisodeDataset, SequenceDataset  # noqa: E402
from raven.data.robomimic_import import RobomimicFile, import_robomimic  # noqa: E402

pytestmark = [pytest.mark.sim, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
CAMERAS = ["agentview", "robot0_eye_in_hand"]
STEPS = 20


def _scripted_command(env, t: int, rng: np.random.Generator) -> np.ndarray:
    """Move above the cube, descend, close the gripper; with noise in every component (7-dim delta command)."""
    eef = env.sim.data.site_xpos[env.robots[0].eef_site_id["right"]]
    cube = env.sim.data.body_xpos[env.cube_body_id]
    goal = cube + np.array([0.0, 0.0, 0.08 if t < 10 else 0.01])
    dpos = np.clip((goal - eef) / 0.05, -1, 1)
    drot = rng.uniform(-0.3, 0.3, 3)
    grip = -1.0 if t < 16 else 1.0
    return np.concatenate([dpos + rng.normal(0, 0.1, 3), drot, [grip]]).clip(-1, 1)


def write_robomimic_file(path: Path, num_demos: int = 2, steps: int = STEPS, old_controller_format: bool = False) -> dict:
    """Run robosuite's Lift with scripted delta commands and record it the way robomimic does.

    robomimic records states and actions while collecting, then extracts observations by replaying the states
    (``dataset_states_to_obs.py``: ``reset_to`` + ``get_observation``, images flipped to top-first).
    """
    import robosuite
    import robosuite as suite
    from robosuite.controllers import load_composite_controller_config
    from robosuite.utils.transform_utils import convert_quat

    controller = load_composite_controller_config(controller="BASIC", robot="Panda")
    env_kwargs = dict(
        has_renderer=False, has_offscreen_renderer=True, ignore_done=True, use_object_obs=True, use_camera_obs=True,
        control_freq=20, controller_configs=controller, robots=["Panda"], camera_depths=False, camera_heights=84,
        camera_widths=84, reward_shaping=False, camera_names=CAMERAS,
    )
    # the collection itself does not need camera observations (they are extracted from the states below)
    env = suite.make("Lift", **{**env_kwargs, "use_camera_obs": False})
    if old_controller_format:  # what robosuite <= 1.4 era files (public robomimic / MimicGen) store
        env_kwargs["controller_configs"] = {
            "type": "OSC_POSE", "input_max": 1, "input_min": -1, "output_max": [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
            "output_min": [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5], "kp": 150, "damping_ratio": 1,
            "impedance_mode": "fixed", "kp_limits": [0, 300], "damping_ratio_limits": [0, 10],
            "position_limits": None, "orientation_limits": None, "uncouple_pos_ori": True, "control_delta": True,
            "interpolation": None, "ramp_ratio": 0.2,
        }
    env_args = {"env_name": "Lift", "env_version": robosuite.__version__, "type": 1, "env_kwargs": env_kwargs}
    record: dict = {"demos": []}
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        total = 0
        for i in range(num_demos):
            env.reset()
            xml = env.sim.model.get_xml()
            states, actions = [], []
            for t in range(steps):
                states.append(np.array(env.sim.get_state().flatten()))
                a = _scripted_command(env, t, rng)
                actions.append(a)
                env.step(a)
            # observation extraction by state replay
            o = {k: [] for k in ("agentview_image", "robot0_eye_in_hand_image", "robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")}
            cube = []
            robot = env.robots[0]
            for state in states:
                env.sim.set_state_from_flattened(state)
                env.sim.forward()
                for c in CAMERAS:
                    o[f"{c}_image"].append(env.sim.render(camera_name=c, height=84, width=84)[::-1])
                o["robot0_eef_pos"].append(np.array(env.sim.data.site_xpos[robot.eef_site_id["right"]]))
                o["robot0_eef_quat"].append(convert_quat(env.sim.data.get_body_xquat(robot.robot_model.eef_name["right"]), to="xyzw"))
                o["robot0_gripper_qpos"].append(np.array(env.sim.data.qpos[robot._ref_gripper_joint_pos_indexes["right"]]))
                cube.append(np.array(env.sim.data.body_xpos[env.cube_body_id]))
            g = data.create_group(f"demo_{i}")
            g.create_dataset("states", data=np.array(states))
            g.create_dataset("actions", data=np.array(actions))
            g.create_dataset("rewards", data=np.zeros(steps))
            g.create_dataset("dones", data=np.zeros(steps, dtype=np.int64))
            og = g.create_group("obs")
            for k, v in o.items():
                og.create_dataset(k, data=np.array(v))
            g.attrs["model_file"] = xml
            g.attrs["num_samples"] = steps
            total += steps
            record["demos"].append({"states": np.array(states), "actions": np.array(actions), "cube": np.array(cube),
                                    "xml": xml, "obs": {k: np.array(v) for k, v in o.items()}})
        data.attrs["total"] = total
        data.attrs["env_args"] = json.dumps(env_args, indent=4)
        mask = f.create_group("mask")
        mask.create_dataset("train", data=np.array([b"demo_0"]))
        mask.create_dataset("valid", data=np.array([f"demo_{num_demos - 1}".encode()]))
    env.close()
    record["env_args"] = env_args
    return record


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
    d = tmp_path_factory.mktemp("robomimic")
    src = d / "lift_ph_image.hdf5"
    record = write_robomimic_file(src)
    summary = import_robomimic(src, d / "raven", cameras=CAMERAS, height=84, width=84, progress=False)
    return record, summary, d / "raven", src


def _load_scene(env, xml: str) -> None:
    env.reset_from_xml_string(env.edit_model_xml(xml))
    env.sim.reset()


def _cube_mask(env, state: np.ndarray, camera: str) -> tuple[np.ndarray, np.ndarray]:
    """Pixels showing the cube (segmentation) and the cube's 8 corners in the world."""
    from raven.sim.cameras import render_segmentation

    env.sim.set_state_from_flattened(state)
    env.sim.forward()
    seg = render_segmentation(env.sim, camera, 84, 84)
    cube_geoms = [env.sim.model.geom_name2id(n) for n in env.cube.contact_geoms + env.cube.visual_geoms]
    gid = env.sim.model.geom_name2id(env.cube.contact_geoms[0])
    half = env.sim.model.geom_size[gid]
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1], indexing="ij")).reshape(3, -1).T
    corners = env.sim.data.geom_xpos[gid] + (signs * half) @ env.sim.data.geom_xmat[gid].reshape(3, 3).T
    return np.isin(seg, cube_geoms), corners


def test_import_structure(imported):
    record, summary, root, _ = imported
    assert summary["episodes"] == [0, 1] and summary["demos"] == ["demo_0", "demo_1"]
    ds = EpisodeDataset(root)
    assert len(ds) == 2 and ds.task == "Lift" and ds.control_freq == 20
    assert ds.camera_models == {c: "pinhole" for c in CAMERAS}
    assert ds.meta["metadata"]["env_args"]["env_name"] == "Lift"
    for i, demo in enumerate(record["demos"]):
        ep = ds.load_episode(i)
        assert ep.num_steps == STEPS
        assert ep.metadata["source_demo"] == f"demo_{i}" and ep.metadata["source_attrs"]["num_samples"] == STEPS
        for c in CAMERAS:
            cam = ep.cameras[c]
            assert cam.rgb.shape == (STEPS, 84, 84, 3) and cam.rgb.std() > 5  # rendered, not blank
            fovy = 45.0 if c == "agentview" else 75.0
            f = 0.5 * 84 / np.tan(np.deg2rad(fovy) / 2)
            np.testing.assert_allclose(cam.intrinsics[:, 0, 0], f, rtol=1e-6)
            np.testing.assert_allclose(cam.intrinsics[:, :2, 2], 41.5)
        # agentview is fixed, the wrist camera moves with the arm
        np.testing.assert_allclose(ep.cameras["agentview"].extrinsics, ep.cameras["agentview"].extrinsics[:1].repeat(STEPS, 0), atol=1e-9)
        assert np.abs(np.diff(ep.cameras["robot0_eye_in_hand"].extrinsics[:, :3, 3], axis=0)).max() > 1e-3
        # the replayed state is the recorded one: grip-site positions and gripper joints agree with robomimic's obs
        np.testing.assert_allclose(ep.robots["robot0"].eef_pos, demo["obs"]["robot0_eef_pos"], atol=1e-6)
        np.testing.assert_allclose(ep.robots["robot0"].gripper, demo["obs"]["robot0_gripper_qpos"], atol=1e-6)
        assert ep.metadata["replay"]["eef_pos_max_error"] < 1e-6
        # images equal robomimic's own (flipped) observations of the same states: orientation is top-first
        for c in CAMERAS:
            diff = np.abs(ep.cameras[c].rgb.astype(int) - demo["obs"][f"{c}_image"].astype(int)).mean()
            flipped = np.abs(ep.cameras[c].rgb[:, ::-1].astype(int) - demo["obs"][f"{c}_image"].astype(int)).mean()
            assert diff < 1.0 and flipped > 3 * diff + 1, (c, diff, flipped)


def test_projection_of_the_cube_lands_on_its_pixels(imported):
    from raven.sim.replay import make_env_from_env_args

    record, _, root, _ = imported
    ds = EpisodeDataset(root)
    env = make_env_from_env_args(record["env_args"])
    try:
        checked = {c: 0 for c in CAMERAS}
        for i, demo in enumerate(record["demos"]):
            ep = ds.load_episode(i)
            _load_scene(env, demo["xml"])
            for t in (0, STEPS // 2, STEPS - 1):
                for c in CAMERAS:
                    mask, corners = _cube_mask(env, demo["states"][t], c)
                    if mask.sum() < 4:
                        continue
                    K, E = ep.cameras[c].intrinsics[t], ep.cameras[c].extrinsics[t]

                    def project(p):
                        x = (p - E[:3, 3]) @ E[:3, :3]  # world -> camera (OpenCV)
                        assert np.all(x[..., 2] > 0)
                        uvw = x @ K.T
                        return uvw[..., :2] / uvw[..., 2:]

                    rows, cols = np.nonzero(mask)
                    uv = project(corners)
                    # every cube pixel lies inside the projected box (occlusion by the fingers only removes pixels)
                    assert cols.min() >= uv[:, 0].min() - 1.0 and cols.max() <= uv[:, 0].max() + 1.0, (c, t)
                    assert rows.min() >= uv[:, 1].min() - 1.0 and rows.max() <= uv[:, 1].max() + 1.0, (c, t)
                    # and, when the cube is seen whole (not cut by the image border), they cover most of it
                    u, v = project(demo["cube"][t])
                    inside = uv.min() > 0 and uv[:, 0].max() < 83 and uv[:, 1].max() < 83
                    if t == 0 and inside:
                        assert mask[int(round(v)), int(round(u))], (c, t, u, v)
                        assert np.hypot(u - cols.mean(), v - rows.mean()) < 1.0
                    checked[c] += 1
        assert checked["agentview"] >= 4 and checked["robot0_eye_in_hand"] >= 2, checked
    finally:
        env.close()


def test_targets_reproduce_the_recorded_commands(imported):
    """Converting the absolute targets back with the OSC's own frames gives the recorded delta commands."""
    record, _, root, _ = imported
    ds = EpisodeDataset(root)
    for i, demo in enumerate(record["demos"]):
        ep = ds.load_episode(i)
        from scipy.spatial.transform import Rotation

        act, rob = ep.actions["robot0"], ep.robots["robot0"]
        R_t = Rotation.from_quat(rob.eef_quat_wxyz[:, [1, 2, 3, 0]]).as_matrix()
        R_g = Rotation.from_quat(act.target_quat_wxyz[:, [1, 2, 3, 0]]).as_matrix()
        # Lift: the Panda's base frame is axis-aligned with the world
        dpos = (act.target_pos - rob.eef_pos) / 0.05
        drot = Rotation.from_matrix(R_g @ np.transpose(R_t, (0, 2, 1))).as_rotvec() / 0.5
        np.testing.assert_allclose(dpos, demo["actions"][:, :3], atol=1e-6)
        np.testing.assert_allclose(drot, demo["actions"][:, 3:6], atol=1e-6)
        np.testing.assert_array_equal(act.gripper[:, 0], demo["actions"][:, 6])
        # the achieved next pose follows the target (OSC tracking lags, but in the commanded direction)
        step = rob.eef_pos[1:] - rob.eef_pos[:-1]
        wanted = act.target_pos[:-1] - rob.eef_pos[:-1]
        cos = (step * wanted).sum(-1) / (np.linalg.norm(step, axis=-1) * np.linalg.norm(wanted, axis=-1) + 1e-12)
        assert np.median(cos[5:]) > 0.5


def test_targets_replayed_by_the_sim_wrapper_give_the_same_commands(imported):
    """RavenSimEnv's "delta" conversion of the imported targets reproduces the recorded commands."""
    sim_env = pytest.importorskip("raven.sim.env")
    record, _, root, _ = imported
    ds = EpisodeDataset(root)
    env = sim_env.RavenSimEnv("Lift", "Panda", cameras=["agentview"], render=False)
    try:
        demo = record["demos"][0]
        env.env.reset_from_xml_string(env.env.edit_model_xml(demo["xml"]))
        env.env.sim.reset()
        ep = ds.load_episode(0)
        for t in range(0, STEPS, 3):
            env.set_sim_state(demo["states"][t])
            cmd = env.command(ep.action(t))
            np.testing.assert_allclose(cmd[:6], demo["actions"][t, :6], atol=1e-5)
            assert cmd[6] == pytest.approx(demo["actions"][t, 6])
    finally:
        env.close()


def test_sampler_on_imported_data(imported):
    _, _, root, _ = imported
    sd = SequenceDataset(root, crop=(76, 76), train=False)
    assert len(sd) == 2 * STEPS
    s = sd[STEPS - 1]
    assert s["obs"]["cameras"]["agentview"]["rgb"].shape == (2, 3, 76, 76)
    assert s["action_is_pad"].sum() == 15
    np.testing.assert_allclose(s["obs"]["cameras"]["agentview"]["intrinsics"][0, :2, 2].numpy(), 41.5 - 4)


def test_old_controller_format_filter_keys_and_cli(tmp_path):
    src = tmp_path / "mimicgen_like.hdf5"
    record = write_robomimic_file(src, num_demos=2, steps=6, old_controller_format=True)
    with RobomimicFile(src) as f:
        assert f.demos == ["demo_0", "demo_1"] and f.filter("valid") == ["demo_1"]
        with pytest.raises(ValueError, match=r"filter_key: 'test' is not in the file's masks"):
            f.filter("test")
    # the CLI, with two worker processes
    out = tmp_path / "out"
    cmd = [sys.executable, str(ROOT / "examples" / "raven" / "import_robomimic.py"), "--input", str(src), "--out", str(out),
           "--cameras", "agentview", "--height", "48", "--width", "64", "--workers", "2", "--no-progress"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    ds = EpisodeDataset(out)
    assert len(ds) == 2
    by_demo = {ds.episode_metadata(i)["source_demo"]: i for i in range(2)}
    assert sorted(by_demo) == ["demo_0", "demo_1"]
    for k, demo in enumerate(record["demos"]):
        ep = ds.load_episode(by_demo[f"demo_{k}"])
        assert ep.cameras["agentview"].rgb.shape == (6, 48, 64, 3)
        np.testing.assert_allclose(ep.cameras["agentview"].intrinsics[0, :2, 2], [31.5, 23.5])
        np.testing.assert_allclose(ep.robots["robot0"].eef_pos, demo["obs"]["robot0_eef_pos"], atol=1e-6)
        # world-frame deltas (robosuite <= 1.4) equal base-frame deltas for Lift's axis-aligned base
        dpos = (ep.actions["robot0"].target_pos - ep.robots["robot0"].eef_pos) / 0.05
        np.testing.assert_allclose(dpos, demo["actions"][:, :3], atol=1e-6)
    # in process, a filter key and a limit; appending to an existing dataset
    summary = import_robomimic(src, out, cameras=["agentview"], height=48, width=64, filter_key="valid",
                               max_episodes=1, progress=False)
    # demo_1 is in the dataset already: importing it again skips it instead of duplicating it (an import resumes)
    assert summary["demos"] == ["demo_1"] and summary["episodes"] == [None] and summary["skipped"] == ["demo_1"]
    assert len(EpisodeDataset(out)) == 2
    with pytest.raises(ValueError, match=r"height/width: the dataset at .* has camera .agentview. at 48x64, got 84x84"):
        import_robomimic(src, out, cameras=["agentview"], height=84, width=84, max_episodes=1, progress=False)


def test_input_errors(tmp_path):
    bad = tmp_path / "bad.hdf5"
    with h5py.File(bad, "w") as f:
        f.create_group("data")
    with pytest.raises(ValueError, match=r"lacks data.attrs\['env_args'\]"):
        RobomimicFile(bad)
    with pytest.raises(ValueError, match="is not a file"):
        RobomimicFile(tmp_path / "missing.hdf5")
    with pytest.raises(ValueError, match="height: expected a positive int"):
        import_robomimic(bad, tmp_path / "o", height=0)
    with pytest.raises(ValueError, match="cameras: expected distinct"):
        import_robomimic(bad, tmp_path / "o", cameras=["a", "a"])

