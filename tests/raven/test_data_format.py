"""RAVEN episode format: validation, HDF5 round trip, atomic writes, missing camera parameters."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from raven.data import (
    ActionStream,
    CameraStream,
    DatasetFormatError,
    DatasetMeta,
    DatasetWriter,
    Episode,
    EpisodeBuilder,
    EpisodeDataset,
    MissingCameraParametersError,
    RobotStream,
    read_episode,
    write_episode,
)

ROOT = Path(__file__).resolve().parents[2]


def random_pose(rng: np.random.Generator, T: int) -> np.ndarray:
    E = np.tile(np.eye(4), (T, 1, 1))
    E[:, :3, :3] = Rotation.random(T, random_state=int(rng.integers(1 << 31))).as_matrix()
    E[:, :3, 3] = rng.normal(size=(T, 3))
    return E


def make_episode(T: int = 12, H: int = 20, W: int = 24, seed: int = 0, cameras=("front", "wrist"), gripper_dim: int = 2,
                 model: str = "pinhole") -> Episode:
    rng = np.random.default_rng(seed)
    K = np.array([[30.0, 0.0, (W - 1) / 2], [0.0, 31.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
    cams = {}
    for c in cameras:
        cams[c] = CameraStream(
            rgb=rng.integers(0, 256, (T, H, W, 3), dtype=np.uint8),
            intrinsics=np.tile(K, (T, 1, 1)),
            extrinsics=random_pose(rng, T),
            model=model,
            distortion=np.tile([0.01, -0.002, 0.0, 0.0], (T, 1)) if model == "fisheye" else None,
        )
    q = Rotation.random(T, random_state=seed).as_quat()[:, [3, 0, 1, 2]]
    robots = {"robot0": RobotStream(eef_pos=rng.normal(size=(T, 3)), eef_quat_wxyz=q, gripper=rng.uniform(0, 0.04, (T, gripper_dim)))}
    actions = {"robot0": ActionStream(target_pos=rng.normal(size=(T, 3)), target_quat_wxyz=q[::-1].copy(),
                                      gripper=rng.choice([-1.0, 1.0], size=(T, 1)))}
    return Episode(cams, robots, actions, {"task": "Lift", "seed": seed, "success": True, "env_args": {"env_name": "Lift", "kw": [1, 2]}})


def assert_episodes_equal(a: Episode, b: Episode) -> None:
    assert a.metadata == b.metadata
    assert set(a.cameras) == set(b.cameras)
    for n in a.cameras:
        ca, cb = a.cameras[n], b.cameras[n]
        assert ca.model == cb.model
        np.testing.assert_array_equal(ca.rgb, cb.rgb)
        for f in ("intrinsics", "extrinsics", "distortion"):
            np.testing.assert_array_equal(getattr(ca, f), getattr(cb, f))
    for group in ("robots", "actions"):
        sa, sb = getattr(a, group), getattr(b, group)
        assert set(sa) == set(sb)
        for n in sa:
            for f in vars(sa[n]):
                np.testing.assert_array_equal(getattr(sa[n], f), getattr(sb[n], f))


# ------------------------------------------------------------------------------------------
# validation
# ------------------------------------------------------------------------------------------


def _cam_kwargs(T=3, H=4, W=5):
    return dict(rgb=np.zeros((T, H, W, 3), np.uint8), intrinsics=np.eye(3), extrinsics=np.eye(4))


def test_camera_stream_broadcasts_fixed_parameters():
    cam = CameraStream(**_cam_kwargs())
    assert cam.intrinsics.shape == (3, 3, 3) and cam.extrinsics.shape == (3, 4, 4)
    np.testing.assert_array_equal(cam.distortion, np.zeros((3, 4)))
    assert cam.image_size == (4, 5) and cam.num_steps == 3


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(model="kb8"), r"camera\.model: expected one of"),
        (dict(rgb=np.zeros((3, 4, 5, 3), np.float32)), r"camera\.rgb: expected dtype uint8"),
        (dict(rgb=np.zeros((3, 4, 5), np.uint8)), r"camera\.rgb: expected shape"),
        (dict(intrinsics=np.zeros((2, 3, 3))), r"camera\.intrinsics: expected shape \(3, 3, 3\)"),
        (dict(intrinsics=np.diag([1.0, 1.0, 2.0])), r"camera\.intrinsics: expected intrinsics of the form"),
        (dict(intrinsics=np.diag([-1.0, 1.0, 1.0])), r"camera\.intrinsics: expected positive focal"),
        (dict(intrinsics=np.full((3, 3), np.nan)), r"camera\.intrinsics: expected finite"),
        (dict(extrinsics=np.diag([1.0, 1.0, -1.0, 1.0])), r"camera\.extrinsics: expected rotation matrices"),
        (dict(extrinsics=2 * np.eye(4)), r"camera\.extrinsics: expected the last row"),
        (dict(distortion=np.ones(4)), r"camera\.distortion: the 'pinhole' model has no distortion"),
        (dict(model="fisheye"), r"camera\.distortion: the 'fisheye' model needs k1\.\.k4"),
        (dict(intrinsics="abc"), r"camera\.intrinsics: expected a numeric array"),
    ],
)
def test_camera_stream_rejects_bad_input(change, match):
    kw = _cam_kwargs()
    kw.update(change)
    with pytest.raises((ValueError, TypeError), match=match):
        CameraStream(**kw)


def test_camera_models_accepted():
    """Every model of geotok's registry is a valid dataset camera model (one registry for both)."""
    from geotok.cameras import CAMERA_MODELS  # not at import: the writer subprocess below imports this module

    for model in sorted(CAMERA_MODELS):
        kw = _cam_kwargs()
        cam = CameraStream(**kw, model=model, distortion=np.array([0.1, 0.0, 0.0, 0.0]) if model == "fisheye" else None)
        assert cam.model == model


def test_robot_and_action_validation():
    q = np.array([[1.0, 0, 0, 0]] * 2)
    r = RobotStream(eef_pos=np.zeros((2, 3)), eef_quat_wxyz=q * 1.0004, gripper=np.zeros(2))
    np.testing.assert_allclose(np.linalg.norm(r.eef_quat_wxyz, axis=-1), 1.0, atol=1e-15)  # normalised
    assert r.gripper.shape == (2, 1)
    with pytest.raises(ValueError, match=r"robot\.eef_quat_wxyz: expected unit quaternions"):
        RobotStream(eef_pos=np.zeros((2, 3)), eef_quat_wxyz=q * 1.1, gripper=np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"robot\.eef_quat_wxyz: expected shape \(2, 4\)"):
        RobotStream(eef_pos=np.zeros((2, 3)), eef_quat_wxyz=q[:1], gripper=np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"robot\.eef_pos: expected finite"):
        RobotStream(eef_pos=np.array([[0, 0, np.inf]] * 2), eef_quat_wxyz=q, gripper=np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"action\.gripper: expected shape \(2, 1\)"):
        ActionStream(target_pos=np.zeros((2, 3)), target_quat_wxyz=q, gripper=np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"action\.target_quat_wxyz: expected unit"):
        ActionStream(target_pos=np.zeros((2, 3)), target_quat_wxyz=np.zeros((2, 4)), gripper=np.zeros((2, 1)))


def test_episode_validation():
    ep = make_episode(T=5)
    with pytest.raises(ValueError, match=r"same number of steps"):
        Episode({"front": CameraStream(**_cam_kwargs(T=4, H=20, W=24))}, ep.robots, ep.actions)
    with pytest.raises(ValueError, match=r"episode\.actions: expected one action stream per robot"):
        Episode(ep.cameras, ep.robots, {"robot1": ep.actions["robot0"]})
    with pytest.raises(ValueError, match=r"episode\.cameras: expected at least one"):
        Episode({}, ep.robots, ep.actions)
    with pytest.raises(ValueError, match=r"episode\.cameras name"):
        Episode({"a/b": ep.cameras["front"]}, ep.robots, ep.actions)
    with pytest.raises(TypeError, match=r"episode\.robots\['robot0'\]: expected a RobotStream"):
        Episode(ep.cameras, {"robot0": ep.actions["robot0"]}, ep.actions)
    with pytest.raises(ValueError, match=r"episode\.metadata: expected JSON-serializable"):
        Episode(ep.cameras, ep.robots, ep.actions, {"x": object()})
    with pytest.raises(ValueError, match=r"episode\.metadata: expected JSON-serializable"):
        Episode(ep.cameras, ep.robots, ep.actions, {"x": float("nan")})
    # numpy values in metadata become plain JSON
    e2 = Episode(ep.cameras, ep.robots, ep.actions, {"seed": np.int64(3), "v": np.arange(2)})
    assert e2.metadata == {"seed": 3, "v": [0, 1]}


def test_from_steps_matches_streams():
    ep = make_episode(T=6)
    obs = [ep.observation(t) for t in range(6)]
    act = [ep.action(t) for t in range(6)]
    assert obs[0]["cameras"]["front"]["distortion"] is None  # pinhole: None in the step dict
    again = Episode.from_steps(obs, act, ep.metadata)
    assert_episodes_equal(ep, again)
    b = EpisodeBuilder()
    b.add_step(obs[0], act[0])
    bad = dict(obs[1], cameras={"front": obs[1]["cameras"]["front"]})
    with pytest.raises(ValueError, match=r"obs\['cameras'\]: expected cameras"):
        b.add_step(bad, act[1])
    no_k = {"cameras": {"front": {k: v for k, v in obs[1]["cameras"]["front"].items() if k != "intrinsics"},
                        "wrist": obs[1]["cameras"]["wrist"]}, "robots": obs[1]["robots"]}
    with pytest.raises(ValueError, match=r"missing 'intrinsics' \(camera parameters are required\)"):
        b.add_step(no_k, act[1])


# ------------------------------------------------------------------------------------------
# files
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("compression", ["gzip", "lzf"])
def test_episode_file_round_trip_and_layout(tmp_path, compression):
    ep = make_episode(T=7, model="fisheye")
    path = write_episode(tmp_path / "ep.h5", ep, compression=compression)
    assert sorted(os.listdir(tmp_path)) == ["ep.h5"]  # no temporary file left
    assert_episodes_equal(ep, read_episode(path))
    with h5py.File(path, "r") as f:
        rgb = f["cameras/front/rgb"]
        assert rgb.chunks == (1, 20, 24, 3) and rgb.compression == compression and rgb.dtype == np.uint8
        assert f["cameras/front"].attrs["model"] == "fisheye"
        assert f["cameras/front"].attrs["image_convention"] == "opencv"
        assert f["cameras/front"].attrs["pixel_center"] == "integer"
        assert f["cameras/wrist/extrinsics"].shape == (7, 4, 4)
        assert set(f["robots/robot0"]) == {"eef_pos", "eef_quat_wxyz", "gripper"}
        assert set(f["actions/robot0"]) == {"target_pos", "target_quat_wxyz", "gripper"}
        assert json.loads(f.attrs["metadata"])["env_args"] == {"env_name": "Lift", "kw": [1, 2]}
        assert f.attrs["num_steps"] == 7


def test_compression_reduces_size_of_smooth_images(tmp_path):
    ep = make_episode(T=10, H=64, W=64)
    for cam in ep.cameras.values():
        cam.rgb[:] = np.linspace(0, 255, 64, dtype=np.uint8)[None, None, :, None]
    path = write_episode(tmp_path / "ep.h5", ep)
    raw = sum(c.rgb.nbytes for c in ep.cameras.values())
    assert path.stat().st_size < raw / 4


def test_write_episode_argument_errors(tmp_path):
    with pytest.raises(TypeError, match="episode: expected an Episode"):
        write_episode(tmp_path / "x.h5", {"cameras": {}})
    with pytest.raises(ValueError, match="path: directory"):
        write_episode(tmp_path / "missing" / "x.h5", make_episode(T=2))
    with pytest.raises(ValueError, match="compression: expected"):
        write_episode(tmp_path / "x.h5", make_episode(T=2), compression="zstd")


def _drop(path: Path, key: str) -> None:
    with h5py.File(path, "a") as f:
        del f[key]


@pytest.mark.parametrize("missing", ["cameras/front/intrinsics", "cameras/wrist/extrinsics", "cameras"])
def test_missing_camera_parameters_rejected(tmp_path, missing):
    w = DatasetWriter(tmp_path / "ds")
    w.add_episode(make_episode(T=4, seed=0))
    w.add_episode(make_episode(T=4, seed=1))
    path = tmp_path / "ds" / "episodes" / "episode_000001.h5"
    _drop(path, missing)
    with pytest.raises(MissingCameraParametersError) as info:
        EpisodeDataset(tmp_path / "ds")
    msg = str(info.value)
    assert "episode_000001.h5" in msg
    if missing != "cameras":
        cam, field = missing.split("/")[1:]
        assert repr(cam) in msg and field in msg
    with pytest.raises(MissingCameraParametersError):
        read_episode(path)
    # lazy check: construction passes, first access of that episode fails
    ds = EpisodeDataset(tmp_path / "ds", check=False)
    ds.load_episode(0)
    with pytest.raises(MissingCameraParametersError):
        ds.load_episode(1)


def test_robomimic_file_given_as_dataset(tmp_path):
    """The likely mistake: passing a robomimic / MimicGen file (no camera parameters) instead of a converted dataset."""
    src = tmp_path / "image.hdf5"
    with h5py.File(src, "w") as f:
        f.create_group("data/demo_0/obs").create_dataset("agentview_image", data=np.zeros((2, 4, 4, 3), np.uint8))
    with pytest.raises(MissingCameraParametersError, match="robomimic / MimicGen file.*import_robomimic.py"):
        EpisodeDataset(src)
    ep_file = write_episode(tmp_path / "one.h5", make_episode(T=2))
    with pytest.raises(DatasetFormatError, match="single RAVEN episode file"):
        EpisodeDataset(ep_file)
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(DatasetFormatError, match="is a file; a RAVEN dataset is a directory"):
        EpisodeDataset(tmp_path / "notes.txt")


def test_not_a_dataset(tmp_path):
    with pytest.raises(DatasetFormatError, match="meta.json is missing"):
        EpisodeDataset(tmp_path)
    (tmp_path / "meta.json").write_text(json.dumps({"format": "zarr-thing"}))
    with pytest.raises(DatasetFormatError, match="expected 'raven-episodes'"):
        EpisodeDataset(tmp_path)


# ------------------------------------------------------------------------------------------
# dataset writer / reader
# ------------------------------------------------------------------------------------------


def test_dataset_round_trip_and_meta(tmp_path):
    root = tmp_path / "ds"
    meta = DatasetMeta(task="Lift", control_freq=20, metadata={"env_args": {"robots": ["Panda"]}, "note": "ü"})
    w = DatasetWriter(root, meta)
    eps = [make_episode(T=5 + i, seed=i) for i in range(3)]
    assert [w.add_episode(e) for e in eps] == [0, 1, 2]
    assert len(w) == 3
    m = json.loads((root / "meta.json").read_text())
    assert m["format"] == "raven-episodes" and m["version"] == 1
    assert m["task"] == "Lift" and m["control_freq"] == 20.0
    assert m["metadata"] == {"env_args": {"robots": ["Panda"]}, "note": "ü"}
    assert m["cameras"] == {c: {"model": "pinhole", "height": 20, "width": 24} for c in ("front", "wrist")}
    assert m["robots"] == {"robot0": {"gripper_dim": 2}}
    assert m["num_episodes"] == 3 and m["num_steps"] == 18
    assert [e["num_steps"] for e in m["episodes"]] == [5, 6, 7]

    ds = EpisodeDataset(root)
    assert len(ds) == 3 and ds.task == "Lift" and ds.control_freq == 20.0
    assert ds.camera_models == {"front": "pinhole", "wrist": "pinhole"}
    assert ds.robot_names == ["robot0"] and ds.gripper_dims == {"robot0": 2}
    assert ds.image_sizes == {"front": (20, 24), "wrist": (20, 24)}
    np.testing.assert_array_equal(ds.episode_lengths, [5, 6, 7])
    for i, e in enumerate(eps):
        assert_episodes_equal(e, ds.load_episode(i))
        assert ds.episode_metadata(i) == e.metadata
    np.testing.assert_array_equal(ds.read_rgb(1, "wrist", [3, 0, 0, 5]), eps[1].cameras["wrist"].rgb[[3, 0, 0, 5]])
    rgb = eps[2].cameras["front"].rgb
    np.testing.assert_array_equal(ds.read_rgb(2, "front", [4, 5]), rgb[4:6])  # contiguous: no fancy-index copy
    np.testing.assert_array_equal(ds.read_rgb(2, "front", np.array([-1, 0])), rgb[[-1, 0]])
    np.testing.assert_array_equal(ds.read_rgb(2, "front", slice(1, 3)), rgb[1:3])
    assert ds.read_rgb(2, "front", []).shape == (0, 20, 24, 3)
    with pytest.raises(IndexError, match="frame indices"):
        ds.read_rgb(2, "front", [0, 7])
    with pytest.raises(KeyError, match="'side' is not one of"):
        ds.read_rgb(2, "side", [0])
    with pytest.raises(ValueError, match="1-D"):
        ds.read_rgb(2, "front", [[0]])

    low = ds.low_dim_arrays()
    np.testing.assert_array_equal(low["robots"]["robot0"]["eef_pos"], np.concatenate([e.robots["robot0"].eef_pos for e in eps]))
    np.testing.assert_array_equal(low["actions"]["robot0"]["gripper"], np.concatenate([e.actions["robot0"].gripper for e in eps]))
    np.testing.assert_array_equal(low["episode"], np.repeat([0, 1, 2], [5, 6, 7]))
    np.testing.assert_array_equal(low["t"][:6], [0, 1, 2, 3, 4, 0])
    assert [i for i, _ in ds.iter_low_dim([2, 0])] == [2, 0]

    # reopening for append keeps everything; mismatching declarations are refused
    w2 = DatasetWriter(root, {"metadata": {"more": 1}})
    assert w2.add_episode(make_episode(T=3, seed=9)) == 3
    assert EpisodeDataset(root).meta["metadata"]["more"] == 1
    with pytest.raises(ValueError, match=r"meta\.task: the dataset .* has 'Lift', got 'Stack'"):
        DatasetWriter(root, {"task": "Stack"})
    with pytest.raises(ValueError, match=r"expected cameras \['front', 'wrist'\]"):
        w2.add_episode(make_episode(T=3, cameras=("front",)))
    with pytest.raises(ValueError, match=r"camera 'front' has height 10"):
        w2.add_episode(make_episode(T=3, H=10))
    with pytest.raises(ValueError, match=r"gripper_dim"):
        w2.add_episode(make_episode(T=3, gripper_dim=1))
    with pytest.raises(ValueError, match=r"meta\.camera_models: the dataset .* has cameras \['front', 'wrist'\], got \['front'\]"):
        DatasetWriter(root, {"camera_models": {"front": "pinhole"}})
    with pytest.raises(ValueError, match=r"meta\.camera_models\['wrist'\]: the dataset has 'pinhole', got 'fisheye'"):
        DatasetWriter(root, {"camera_models": {"front": "pinhole", "wrist": "fisheye"}})
    with pytest.raises(ValueError, match=r"meta\.robot_names: the dataset .* has robots \['robot0'\]"):
        DatasetWriter(root, {"robot_names": ["robot0", "robot1"]})
    assert set(EpisodeDataset(root).meta["cameras"]) == {"front", "wrist"}  # refused declarations change nothing
    with pytest.raises(ValueError, match=r"meta\.camera_models\['front'\]: expected one of"):
        DatasetWriter(tmp_path / "other", {"camera_models": {"front": "orthographic"}})
    with pytest.raises(ValueError, match=r"meta: unknown fields \['fps'\]"):
        DatasetWriter(tmp_path / "other", {"fps": 3})
    assert len(EpisodeDataset(root)) == 4
    assert not [n for n in os.listdir(root / "episodes") if n.startswith(".")]


def test_streaming_recorder_matches_add_episode(tmp_path):
    ep = make_episode(T=6, seed=3)
    w = DatasetWriter(tmp_path / "ds")
    with w.record_episode({"seed": 3}) as rec:
        for t in range(ep.num_steps):
            rec.add_step(ep.observation(t), ep.action(t))
        assert rec.num_steps == 6
        rec.metadata.update(task="Lift", success=True, env_args=ep.metadata["env_args"])
    assert rec.index == 0
    assert_episodes_equal(ep, EpisodeDataset(tmp_path / "ds").load_episode(0))
    assert EpisodeDataset(tmp_path / "ds").meta["episodes"][0]["success"] is True
    # discard: nothing written
    with w.record_episode() as rec:
        rec.add_step(ep.observation(0), ep.action(0))
        rec.discard()
    assert rec.commit() is None and len(w) == 1
    # an empty episode is an error, not a file
    with pytest.raises(ValueError, match="at least one step"):
        with w.record_episode():
            pass
    assert len(w) == 1


def test_exception_mid_episode_leaves_no_half_episode(tmp_path):
    ep = make_episode(T=6)
    w = DatasetWriter(tmp_path / "ds")
    w.add_episode(ep)
    with pytest.raises(RuntimeError, match="robot fell over"):
        with w.record_episode() as rec:
            for t in range(4):
                rec.add_step(ep.observation(t), ep.action(t))
            raise RuntimeError("robot fell over")
    assert os.listdir(tmp_path / "ds" / "episodes") == ["episode_000000.h5"]
    ds = EpisodeDataset(tmp_path / "ds")
    assert len(ds) == 1 and ds.meta["num_episodes"] == 1


_KILLED_WRITER = textwrap.dedent(
    """
    import sys, time
    sys.path.insert(0, {tests!r}); sys.path.insert(0, {raven!r})
    from test_data_format import make_episode
    from raven.data import DatasetWriter
    w = DatasetWriter(sys.argv[1], {{"task": "Lift"}})
    for i in range(2):
        w.add_episode(make_episode(T=5, seed=i))
    ep = make_episode(T=50, seed=7)
    with w.record_episode() as rec:
        for t in range(50):
            rec.add_step(ep.observation(t), ep.action(t))
            if t == 20:
                open(sys.argv[2], "w").write("mid-episode")
                time.sleep(60)
    """
)


def test_sigkill_mid_episode_keeps_finished_episodes(tmp_path):
    root, flag = tmp_path / "ds", tmp_path / "flag"
    script = _KILLED_WRITER.format(tests=str(Path(__file__).parent), raven=str(ROOT / "examples" / "raven"))
    proc = subprocess.Popen([sys.executable, "-c", script, str(root), str(flag)])
    try:
        deadline = time.time() + 120
        while not flag.exists():
            assert proc.poll() is None, "writer exited early"
            assert time.time() < deadline, "writer did not reach the middle of the episode"
            time.sleep(0.05)
        hidden = [n for n in os.listdir(root / "episodes") if n.startswith(".tmp-")]
        assert len(hidden) == 1  # the episode in progress lives in a hidden temporary file
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    ds = EpisodeDataset(root)
    assert len(ds) == 2 and ds.meta["num_episodes"] == 2
    for i in range(2):
        assert ds.load_episode(i).num_steps == 5
    # the next writer cleans the dead process' temporary file and continues the numbering
    w = DatasetWriter(root)
    assert not [n for n in os.listdir(root / "episodes") if n.startswith(".")]
    assert w.add_episode(make_episode(T=3)) == 2


_PARALLEL_WRITER = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {tests!r}); sys.path.insert(0, {raven!r})
    from test_data_format import make_episode
    from raven.data import DatasetWriter
    w = DatasetWriter(sys.argv[1], {{"task": "Lift"}})
    for i in range(3):
        w.add_episode(make_episode(T=4, seed=int(sys.argv[2]) * 10 + i))
    """
)


def test_parallel_writers_share_a_dataset(tmp_path):
    root = tmp_path / "ds"
    script = _PARALLEL_WRITER.format(tests=str(Path(__file__).parent), raven=str(ROOT / "examples" / "raven"))
    procs = [subprocess.Popen([sys.executable, "-c", script, str(root), str(k)]) for k in range(2)]
    assert [p.wait(timeout=120) for p in procs] == [0, 0]
    ds = EpisodeDataset(root)
    assert len(ds) == 6 and ds.episode_indices == list(range(6))
    assert ds.meta["num_episodes"] == 6 and ds.meta["num_steps"] == 24
    seeds = sorted(ds.episode_metadata(i)["seed"] for i in range(6))
    assert seeds == [0, 1, 2, 10, 11, 12]


def test_episode_dataset_pickles_without_handles(tmp_path):
    import pickle

    w = DatasetWriter(tmp_path / "ds")
    w.add_episode(make_episode(T=4))
    ds = EpisodeDataset(tmp_path / "ds")
    ds.load_episode(0)  # opens a handle
    clone = pickle.loads(pickle.dumps(ds))
    assert clone._handles == {}
    assert clone.load_episode(0).num_steps == 4


@settings(max_examples=25)
@given(
    T=st.integers(1, 6),
    meta=st.dictionaries(
        st.text(min_size=1, max_size=8),
        st.recursive(
            st.none() | st.booleans() | st.integers(-(2**53), 2**53) | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=10),
            lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=5), children, max_size=3),
            max_leaves=8,
        ),
        max_size=4,
    ),
)
def test_metadata_json_round_trip(tmp_path_factory, T, meta):
    d = tmp_path_factory.mktemp("meta")
    ep = make_episode(T=T, H=4, W=4)
    ep = Episode(ep.cameras, ep.robots, ep.actions, meta)
    assert ep.metadata == meta
    assert read_episode(write_episode(d / "e.h5", ep)).metadata == meta
    w = DatasetWriter(d / "ds", {"metadata": meta})
    assert EpisodeDataset(d / "ds").meta["metadata"] == meta
    assert w.meta["metadata"] == meta


def test_meta_behind_the_files_is_reconciled(tmp_path):
    """A crash between an episode's rename and the meta.json update loses nothing."""
    root = tmp_path / "ds"
    w = DatasetWriter(root, {"task": "Lift"})
    w.add_episode(make_episode(T=4, seed=0))
    stale = (root / "meta.json").read_text()
    w.add_episode(make_episode(T=6, seed=1))
    (root / "meta.json").write_text(stale)  # as if the process died right after os.replace of episode 1
    ds = EpisodeDataset(root)
    assert len(ds) == 2 and ds.num_steps(1) == 6 and list(ds.episode_lengths) == [4, 6]
    DatasetWriter(root)
    m = json.loads((root / "meta.json").read_text())
    assert m["num_episodes"] == 2 and m["num_steps"] == 10
    # a meta.json from before the first episode (no cameras declared yet)
    meta = json.loads(stale)
    meta.update(cameras={}, robots={}, episodes=[], num_episodes=0, num_steps=0)
    (root / "meta.json").write_text(json.dumps(meta))
    ds = EpisodeDataset(root)
    assert ds.camera_models == {"front": "pinhole", "wrist": "pinhole"} and ds.robot_names == ["robot0"]
