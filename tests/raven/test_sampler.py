"""SequenceDataset: the training-sample contract, padding, crops with intrinsics, splits, DataLoader workers."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from geotok.cameras import PinholeCamera
from geotok.cameras.image_ops import resize_image
from raven.data import (
    ActionStream,
    CameraStream,
    DatasetWriter,
    Episode,
    EpisodeDataset,
    RobotStream,
    SequenceDataset,
    center_crop_observation,
    split_episodes,
)
from raven.data.transforms import resize_observation

H, W = 32, 36


def coded_episode(T: int, seed: int, H: int = H, W: int = W, cameras=("front", "wrist")) -> Episode:
    """Pixels encode (step, row, column); low-dim values encode the step, so indexing can be read back."""
    rng = np.random.default_rng(seed)
    t, i, j = np.meshgrid(np.arange(T), np.arange(H), np.arange(W), indexing="ij")
    rgb = np.stack([t, i, j], axis=-1).astype(np.uint8)
    K = np.array([[40.0, 0.0, (W - 1) / 2], [0.0, 41.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
    cams = {}
    for c in cameras:
        E = np.tile(np.eye(4), (T, 1, 1))
        E[:, :3, :3] = Rotation.random(T, random_state=seed).as_matrix()
        E[:, :3, 3] = np.arange(T)[:, None] * [1.0, 0.0, 0.0]
        cams[c] = CameraStream(rgb=rgb.copy(), intrinsics=np.tile(K, (T, 1, 1)), extrinsics=E)
    q = Rotation.random(T, random_state=seed + 1).as_quat()[:, [3, 0, 1, 2]]
    steps = np.arange(T, dtype=np.float64)
    robots = {"robot0": RobotStream(eef_pos=np.stack([steps, steps * 0 + seed, -steps], -1), eef_quat_wxyz=q,
                                    gripper=np.stack([steps, -steps], -1))}
    actions = {"robot0": ActionStream(target_pos=np.stack([steps + 0.5, steps * 0 + seed, steps], -1),
                                      target_quat_wxyz=q, gripper=np.where(steps % 2 == 0, -1.0, 1.0)[:, None])}
    return Episode(cams, robots, actions, {"seed": seed, "success": True})


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("seqds") / "ds"
    w = DatasetWriter(root, {"task": "Lift", "control_freq": 20})
    for k, T in enumerate([20, 7, 25, 3]):
        w.add_episode(coded_episode(T, seed=k))
    return root


def test_sample_contract(dataset_root):
    sd = SequenceDataset(dataset_root, obs_steps=2, action_steps=16, crop=(28, 30), train=True)
    assert len(sd) == 20 + 7 + 25 + 3
    assert sd.camera_models == {"front": "pinhole", "wrist": "pinhole"}
    assert sd.image_sizes == {"front": (28, 30), "wrist": (28, 30)} and sd.gripper_dims == {"robot0": 2}
    s = sd[5]
    assert set(s) == {"obs", "action", "action_is_pad", "episode", "t"}
    j, t = sd.locate(5)  # the sample names its episode (in the dataset) and step: a bad batch can be reported
    assert int(s["episode"]) == j and int(s["t"]) == t
    assert set(s["obs"]) == {"cameras", "robots"}
    expect_cam = {"rgb": ((2, 3, 28, 30), torch.uint8), "intrinsics": ((2, 3, 3), torch.float32),
                  "extrinsics": ((2, 4, 4), torch.float32), "distortion": ((2, 4), torch.float32)}
    for c in ("front", "wrist"):
        assert {k: (tuple(v.shape), v.dtype) for k, v in s["obs"]["cameras"][c].items()} == expect_cam
    assert {k: (tuple(v.shape), v.dtype) for k, v in s["obs"]["robots"]["robot0"].items()} == {
        "eef_pos": ((2, 3), torch.float32), "eef_quat_wxyz": ((2, 4), torch.float32), "gripper": ((2, 2), torch.float32)}
    assert {k: (tuple(v.shape), v.dtype) for k, v in s["action"]["robot0"].items()} == {
        "target_pos": ((16, 3), torch.float32), "target_quat_wxyz": ((16, 4), torch.float32), "gripper": ((16, 1), torch.float32)}
    assert s["action_is_pad"].dtype == torch.bool and s["action_is_pad"].shape == (16,)
    assert torch.all(s["obs"]["cameras"]["front"]["distortion"] == 0)


@pytest.mark.parametrize("obs_steps, action_steps", [(2, 16), (1, 4), (3, 8)])
def test_indexing_and_padding(dataset_root, obs_steps, action_steps):
    sd = SequenceDataset(dataset_root, obs_steps=obs_steps, action_steps=action_steps, crop=None)
    ds = EpisodeDataset(dataset_root)
    lengths = ds.episode_lengths
    seen = []
    for idx in range(len(sd)):
        e, t = sd.locate(idx)
        seen.append((e, t))
        T = int(lengths[e])
        s = sd[idx]
        obs_t = np.clip(np.arange(t - obs_steps + 1, t + 1), 0, T - 1)
        act_t = np.minimum(np.arange(t, t + action_steps), T - 1)
        np.testing.assert_array_equal(s["obs"]["robots"]["robot0"]["eef_pos"][:, 0].numpy(), obs_t)
        np.testing.assert_array_equal(s["obs"]["robots"]["robot0"]["eef_pos"][:, 1].numpy(), e)
        np.testing.assert_array_equal(s["action"]["robot0"]["target_pos"][:, 0].numpy(), act_t + 0.5)
        np.testing.assert_array_equal(s["action_is_pad"].numpy(), np.arange(t, t + action_steps) > T - 1)
        # frames of the right steps (red channel = step), camera poses of the right steps (x = step)
        np.testing.assert_array_equal(s["obs"]["cameras"]["wrist"]["rgb"][:, 0, 0, 0].numpy(), obs_t)
        np.testing.assert_array_equal(s["obs"]["cameras"]["front"]["extrinsics"][:, 0, 3].numpy(), obs_t)
    assert seen == [(e, t) for e in range(len(lengths)) for t in range(lengths[e])]


def test_centre_crop_at_eval_and_intrinsics(dataset_root):
    sd = SequenceDataset(dataset_root, crop=(24, 30), train=False)
    top, left = 4, 3  # (H - h) // 2, (W - w) // 2
    for idx in (0, 17, 40):
        s = sd[idx]
        for c in ("front", "wrist"):
            rgb = s["obs"]["cameras"][c]["rgb"].numpy()
            assert np.all(rgb[:, 1, 0, 0] == top) and np.all(rgb[:, 2, 0, 0] == left)
            K = s["obs"]["cameras"][c]["intrinsics"][0].numpy()
            np.testing.assert_allclose(K[:2, 2], [(W - 1) / 2 - left, (H - 1) / 2 - top])
            np.testing.assert_allclose([K[0, 0], K[1, 1]], [40.0, 41.0])
    # same as the policy-side preprocessing of one observation step
    ds = EpisodeDataset(dataset_root)
    ep = ds.load_episode(0)
    e, t = sd.locate(5)
    obs = center_crop_observation(ep.observation(t), (24, 30))
    np.testing.assert_array_equal(obs["cameras"]["front"]["rgb"].transpose(2, 0, 1), sd[5]["obs"]["cameras"]["front"]["rgb"][-1].numpy())
    np.testing.assert_allclose(obs["cameras"]["front"]["intrinsics"], sd[5]["obs"]["cameras"]["front"]["intrinsics"][-1].numpy())
    assert ep.observation(t)["cameras"]["front"]["rgb"].shape == (H, W, 3)  # input untouched


def test_random_crop_shared_over_history_and_consistent_with_intrinsics(dataset_root):
    torch.manual_seed(0)
    sd = SequenceDataset(dataset_root, obs_steps=3, crop=(20, 20), train=True)
    offsets = set()
    for _ in range(30):
        s = sd[10]
        for c in ("front", "wrist"):
            rgb = s["obs"]["cameras"][c]["rgb"].numpy()
            top, left = int(rgb[0, 1, 0, 0]), int(rgb[0, 2, 0, 0])
            assert np.all(rgb[:, 1, 0, 0] == top) and np.all(rgb[:, 2, 0, 0] == left)  # same window for all steps
            # the window is contiguous: pixel (r, c) of the crop is pixel (top + r, left + c) of the frame
            np.testing.assert_array_equal(rgb[:, 1, :, 0], top + np.arange(20)[None, :].repeat(3, 0))
            np.testing.assert_array_equal(rgb[:, 2, 0, :], left + np.arange(20)[None, :].repeat(3, 0))
            K = s["obs"]["cameras"][c]["intrinsics"].numpy()
            np.testing.assert_allclose(K[:, 0, 2], (W - 1) / 2 - left)
            np.testing.assert_allclose(K[:, 1, 2], (H - 1) / 2 - top)
            offsets.add((c, top, left))
    assert len(offsets) > 10  # crops vary (and differ between cameras)
    torch.manual_seed(1)
    a = [sd[3]["obs"]["cameras"]["front"]["rgb"] for _ in range(3)]
    torch.manual_seed(1)
    b = [sd[3]["obs"]["cameras"]["front"]["rgb"] for _ in range(3)]
    assert all(torch.equal(x, y) for x, y in zip(a, b))  # reproducible under torch's seed


def test_batched_fetch_equals_one_sample_at_a_time(dataset_root):
    """``__getitems__`` (what a DataLoader calls per batch) returns the samples ``__getitem__`` returns: exactly
    at evaluation (centre crop), and at training each sample's random window matches its own intrinsics."""
    indices = [0, 10, 21, 25, 51, 53, -1]
    sd = SequenceDataset(dataset_root, obs_steps=2, crop=(20, 24), train=False)
    for one, batched in zip([sd[i] for i in indices], sd.__getitems__(indices)):
        flat_one, flat_batched = _flatten(one), _flatten(batched)
        assert flat_one.keys() == flat_batched.keys()
        for key in flat_one:
            assert torch.equal(flat_one[key], flat_batched[key]), key
    train = SequenceDataset(dataset_root, obs_steps=2, crop=(20, 24), train=True, generator=torch.Generator().manual_seed(0))
    windows = set()
    for i, s in zip(indices, train.__getitems__(indices)):
        e, t = train.locate(i)
        for c in ("front", "wrist"):
            rgb = s["obs"]["cameras"][c]["rgb"].numpy()
            top, left = int(rgb[0, 1, 0, 0]), int(rgb[0, 2, 0, 0])
            np.testing.assert_array_equal(rgb[:, 0, 0, 0], np.clip([t - 1, t], 0, None))  # its own steps
            np.testing.assert_array_equal(rgb[:, 1, :, 0], top + np.arange(20)[None, :].repeat(2, 0))
            np.testing.assert_array_equal(rgb[:, 2, 0, :], left + np.arange(24)[None, :].repeat(2, 0))
            K = s["obs"]["cameras"][c]["intrinsics"].numpy()
            np.testing.assert_allclose(K[:, 0, 2], (W - 1) / 2 - left)
            np.testing.assert_allclose(K[:, 1, 2], (H - 1) / 2 - top)
            windows.add((top, left))
    assert len(windows) > 1  # a window per sample, not one per batch
    with pytest.raises(IndexError, match="index"):
        sd.__getitems__([0, len(sd)])


def test_a_subclass_that_overrides_getitem_keeps_it_in_batches(dataset_root):
    """The DataLoader calls ``__getitems__``; a subclass that changes single samples must still be what it loads."""

    class Marked(SequenceDataset):
        def __getitem__(self, index):
            item = super().__getitem__(index)
            item["t"] = torch.tensor(-1)
            return item

    sd = Marked(dataset_root, obs_steps=1, crop=(20, 24), train=False)
    batch = next(iter(torch.utils.data.DataLoader(sd, batch_size=5)))
    assert torch.equal(batch["t"], torch.full((5,), -1))


def _flatten(sample, prefix=""):
    out = {}
    for k, v in sample.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def test_projection_lands_on_the_marked_pixel_after_crop_and_resize(tmp_path):
    """A world point marked in the image projects, with the sampler's K and extrinsics, onto the same mark."""
    rng = np.random.default_rng(0)
    T, Hs, Ws = 4, 48, 64
    K = np.array([[50.0, 0.0, 31.5], [0.0, 52.0, 23.5], [0.0, 0.0, 1.0]])
    E = np.tile(np.eye(4), (T, 1, 1))
    E[:, :3, :3] = Rotation.random(T, random_state=1).as_matrix()
    E[:, :3, 3] = rng.normal(size=(T, 3))
    rgb = np.zeros((T, Hs, Ws, 3), np.uint8)
    points = []
    for t in range(T):
        u, v = rng.integers(12, Ws - 12), rng.integers(12, Hs - 12)
        x_cam = np.linalg.solve(K, [u, v, 1.0]) * 2.0
        points.append(E[t, :3, :3] @ x_cam + E[t, :3, 3])
        rgb[t, v - 1 : v + 2, u - 1 : u + 2] = 255
    ep = coded_episode(T, 0, cameras=("front",))
    ep = Episode({"front": CameraStream(rgb=rgb, intrinsics=K, extrinsics=E)}, ep.robots, ep.actions)
    DatasetWriter(tmp_path / "ds").add_episode(ep)
    checked = 0
    for resize, crop in [(None, (40, 40)), ((24, 32), (20, 26)), ((96, 128), (80, 100))]:
        sd = SequenceDataset(tmp_path / "ds", obs_steps=1, crop=crop, resize=resize, train=True)
        assert sd.stored_image_sizes == {"front": (Hs, Ws)}
        assert sd.frame_sizes == {"front": resize or (Hs, Ws)} and sd.image_sizes == {"front": crop}
        for t in range(T):
            for _ in range(3):
                s = sd[t]["obs"]["cameras"]["front"]
                img = s["rgb"][0, 0].numpy().astype(float)
                Kc, Ec = s["intrinsics"][0].numpy().astype(float), s["extrinsics"][0].numpy().astype(float)
                x = Ec[:3, :3].T @ (points[t] - Ec[:3, 3])
                uv = (Kc @ x)[:2] / x[2]
                sy, sx = (resize[0] / Hs, resize[1] / Ws) if resize else (1.0, 1.0)
                if img.sum() < 0.99 * 9 * 255 * sx * sy:  # mark (partly) cropped away
                    continue
                vv, uu = np.mgrid[: img.shape[0], : img.shape[1]]
                centroid = np.array([(img * uu).sum(), (img * vv).sum()]) / img.sum()
                np.testing.assert_allclose(uv, centroid, atol=0.35)
                checked += 1
    assert checked >= 15


def test_dataloader_workers(dataset_root):
    sd = SequenceDataset(dataset_root, crop=(28, 28), train=True)
    sd[0]  # handles opened in the parent must not leak into the workers
    loader = torch.utils.data.DataLoader(sd, batch_size=8, shuffle=True, num_workers=2,
                                         generator=torch.Generator().manual_seed(0))
    n = 0
    for batch in loader:
        assert batch["obs"]["cameras"]["front"]["rgb"].shape[1:] == (2, 3, 28, 28)
        assert batch["action"]["robot0"]["target_pos"].shape[1:] == (16, 3)
        n += batch["action_is_pad"].shape[0]
    assert n == len(sd)
    clone = pickle.loads(pickle.dumps(sd))
    assert torch.equal(clone[3]["action"]["robot0"]["target_pos"], sd[3]["action"]["robot0"]["target_pos"])
    # what the workers read (through their own handles, the parent's still open) is what the parent reads
    ev = SequenceDataset(dataset_root, crop=(28, 28), train=False)
    want = [ev[i] for i in range(len(ev))]
    got = [s for b in torch.utils.data.DataLoader(ev, batch_size=16, num_workers=2) for s in _unbatch(b)]
    assert len(got) == len(want)
    for a, b in zip(got, want):
        for c in ("front", "wrist"):
            for k in ("rgb", "intrinsics", "extrinsics"):
                assert torch.equal(a["obs"]["cameras"][c][k], b["obs"]["cameras"][c][k])
        assert torch.equal(a["action"]["robot0"]["target_pos"], b["action"]["robot0"]["target_pos"])
        assert torch.equal(a["action_is_pad"], b["action_is_pad"])


def test_given_generator_is_decorrelated_across_workers(dataset_root):
    """Workers inherit the generator's state; without reseeding, worker k's i-th crop would equal worker 0's."""
    sd = SequenceDataset(dataset_root, crop=(20, 20), train=True, generator=torch.Generator().manual_seed(5))
    loader = torch.utils.data.DataLoader(sd, batch_size=1, num_workers=2)  # batches alternate between workers
    K = [b["obs"]["cameras"]["front"]["intrinsics"][0, 0, :2, 2] for _, b in zip(range(24), loader)]
    pairs = [torch.equal(K[2 * i], K[2 * i + 1]) for i in range(12)]
    assert not all(pairs)
    again = [b["obs"]["cameras"]["front"]["intrinsics"][0, 0, :2, 2] for _, b in zip(range(24), loader)]
    assert all(torch.equal(a, b) for a, b in zip(K, again))  # still reproducible


def _unbatch(batch):
    """Split a collated batch back into per-sample dicts."""
    n = batch["action_is_pad"].shape[0]

    def pick(x, i):
        return {k: pick(v, i) for k, v in x.items()} if isinstance(x, dict) else x[i]

    return [pick(batch, i) for i in range(n)]


def test_subsets_split_and_low_dim(dataset_root):
    train_idx, val_idx = split_episodes(4, 0.25, seed=0)
    assert sorted(train_idx + val_idx) == [0, 1, 2, 3] and len(val_idx) == 1
    sd = SequenceDataset(dataset_root, episodes=train_idx, crop=None)
    lengths = EpisodeDataset(dataset_root).episode_lengths
    assert len(sd) == int(sum(lengths[i] for i in train_idx))
    assert {sd.locate(i)[0] for i in range(len(sd))} == set(train_idx)
    low = sd.low_dim_arrays()
    np.testing.assert_array_equal(low["robots"]["robot0"]["eef_pos"][:, 1], np.repeat(train_idx, lengths[train_idx]))
    per_ep = list(sd.iter_low_dim())
    assert [e for e, _ in per_ep] == train_idx
    assert all(d["actions"]["robot0"]["target_pos"].shape == (lengths[e], 3) for e, d in per_ep)
    tr, va = sd.split(0.34, seed=1)
    assert tr.train and not va.train
    assert set(tr.episodes) | set(va.episodes) == set(train_idx) and not set(tr.episodes) & set(va.episodes)
    sub = SequenceDataset(dataset_root, cameras=["wrist"], crop=None)
    assert list(sub[0]["obs"]["cameras"]) == ["wrist"]


def test_split_episodes_properties():
    for n in (1, 2, 5, 100):
        for frac in (0.0, 0.1, 0.5, 0.9):
            tr, va = split_episodes(n, frac, seed=3)
            assert sorted(tr + va) == list(range(n)) and len(tr) >= 1
            if frac > 0 and n >= 2:
                assert len(va) >= 1
            assert (tr, va) == split_episodes(n, frac, seed=3)
    assert split_episodes(100, 0.1, seed=0) != split_episodes(100, 0.1, seed=1)
    with pytest.raises(ValueError, match="val_fraction"):
        split_episodes(10, 1.0)
    with pytest.raises(ValueError, match="n: expected a positive"):
        split_episodes(0, 0.1)


def test_argument_errors(dataset_root, tmp_path):
    with pytest.raises(ValueError, match=r"crop: \(40, 40\) is larger than camera 'front'"):
        SequenceDataset(dataset_root, crop=(40, 40))
    with pytest.raises(ValueError, match="obs_steps: expected a positive int"):
        SequenceDataset(dataset_root, obs_steps=0)
    with pytest.raises(ValueError, match="episodes: index 9 out of range"):
        SequenceDataset(dataset_root, episodes=[9])
    with pytest.raises(ValueError, match=r"cameras: \['top'\] not in"):
        SequenceDataset(dataset_root, cameras=["top"])
    with pytest.raises(TypeError, match="source: expected"):
        SequenceDataset(3)
    DatasetWriter(tmp_path / "empty")
    with pytest.raises(ValueError, match="has no episodes"):
        SequenceDataset(tmp_path / "empty")


# ------------------------------------------------------------------------------------------
# crops and resizes: geotok's camera models and image operations, the same numbers as before
# ------------------------------------------------------------------------------------------


def _crop_oracle(K: np.ndarray, top: int, left: int) -> np.ndarray:
    """The crop of the intrinsics written out in numpy (RAVEN's formula before it used geotok)."""
    K = K.astype(np.float64, copy=True)
    K[..., 0, 2] -= left
    K[..., 1, 2] -= top
    return K


def _resize_oracle(K: np.ndarray, in_size: tuple[int, int], out_size: tuple[int, int]) -> np.ndarray:
    """``fx' = fx W'/W``, ``cx' = (cx + 1/2) W'/W - 1/2`` (and rows), in numpy."""
    sy, sx = out_size[0] / in_size[0], out_size[1] / in_size[1]
    K = K.astype(np.float64, copy=True)
    K[..., 0, :2] *= sx
    K[..., 0, 2] = (K[..., 0, 2] + 0.5) * sx - 0.5
    K[..., 1, 1] *= sy
    K[..., 1, 2] = (K[..., 1, 2] + 0.5) * sy - 0.5
    return K


@pytest.mark.parametrize("resize", [None, (40, 44), (20, 26)])
def test_sampler_crop_is_camera_model_crop(dataset_root, resize):
    """The sampler's intrinsics are CameraModel.resize then .crop of the stored ones, and equal the numpy
    formulas to the last bit (after the float32 cast); windows are drawn per camera, top then left."""
    seed, (h, w) = 7, (18, 24)
    sd = SequenceDataset(dataset_root, obs_steps=2, crop=(h, w), resize=resize, train=True,
                         generator=torch.Generator().manual_seed(seed))
    ds = EpisodeDataset(dataset_root)
    gen = torch.Generator().manual_seed(seed)
    for idx in (0, 9, 31, 50):
        s = sd[idx]
        e, t = sd.locate(idx)
        ep = ds.load_episode(e)
        steps = np.clip(np.arange(t - 1, t + 1), 0, ep.num_steps - 1)
        for c in sd.camera_names:
            K = ep.cameras[c].intrinsics[steps]
            cam = PinholeCamera(torch.from_numpy(K), width=W, height=H)
            K_oracle = K
            if resize is not None:
                cam = cam.resize(*resize)
                K_oracle = _resize_oracle(K, (H, W), resize)
            top = int(torch.randint(0, cam.height - h + 1, (1,), generator=gen))
            left = int(torch.randint(0, cam.width - w + 1, (1,), generator=gen))
            got = s["obs"]["cameras"][c]["intrinsics"]
            assert torch.equal(got, cam.crop(top, left, h, w).intrinsics.to(torch.float32))
            assert np.array_equal(got.numpy(), _crop_oracle(K_oracle, top, left).astype(np.float32))
            if resize is None:  # the coded pixels name the window
                rgb = s["obs"]["cameras"][c]["rgb"].numpy()
                assert (int(rgb[0, 1, 0, 0]), int(rgb[0, 2, 0, 0])) == (top, left)
    ds.close()


def test_sampler_resize_is_geotok_resize_image(dataset_root):
    """Resized frames are geotok.cameras.image_ops.resize_image's (one resampler for the library and RAVEN)."""
    sd = SequenceDataset(dataset_root, obs_steps=2, crop=None, resize=(20, 26), train=False)
    ds = EpisodeDataset(dataset_root)
    e, t = sd.locate(12)
    frames = torch.from_numpy(ds.load_episode(e).cameras["front"].rgb[[t - 1, t]]).permute(0, 3, 1, 2)
    cam = PinholeCamera(torch.from_numpy(ds.load_episode(e).cameras["front"].intrinsics[[t - 1, t]]), width=W, height=H)
    expect, _ = resize_image(frames, cam, 20, 26)
    assert torch.equal(sd[12]["obs"]["cameras"]["front"]["rgb"], expect)
    ds.close()


@st.composite
def camera_and_window(draw):
    Hh, Ww = draw(st.integers(4, 120)), draw(st.integers(4, 120))
    h, w = draw(st.integers(1, Hh)), draw(st.integers(1, Ww))
    f = st.floats(5.0, 500.0)
    K = np.array([[draw(f), draw(st.floats(-2, 2)), draw(st.floats(-0.5, Ww - 0.5))],
                  [0.0, draw(f), draw(st.floats(-0.5, Hh - 0.5))], [0.0, 0.0, 1.0]])
    x = np.array([draw(st.floats(-3, 3)), draw(st.floats(-3, 3)), draw(st.floats(0.1, 10))])
    return (Hh, Ww), (h, w), K, x


@settings(max_examples=40, deadline=None)
@given(camera_and_window(), st.sampled_from(["crop", "resize"]))
def test_observation_crop_and_resize_keep_points_on_their_pixels(args, op):
    """A point projecting to (u, v) in the frame projects to (u - left, v - top) in the centre crop and to
    ((u + 1/2) W'/W - 1/2, ...) in the resized frame; the crop's pixels are the frame's."""
    (Hh, Ww), (h, w), K, x = args
    rgb = (np.arange(Hh * Ww * 3).reshape(Hh, Ww, 3) % 251).astype(np.uint8)
    obs = {"cameras": {"c": {"rgb": rgb, "intrinsics": K, "extrinsics": np.eye(4), "model": "pinhole",
                             "distortion": None}}, "robots": {}}
    uv = (K @ x)[:2] / x[2]
    if op == "crop":
        out = center_crop_observation(obs, (h, w))["cameras"]["c"]
        top, left = (Hh - h) // 2, (Ww - w) // 2
        expect = uv - [left, top]
        np.testing.assert_array_equal(out["rgb"], rgb[top : top + h, left : left + w])
    else:
        out = resize_observation(obs, (h, w))["cameras"]["c"]
        expect = (uv + 0.5) * [w / Ww, h / Hh] - 0.5
        assert out["rgb"].shape == (h, w, 3) and out["rgb"].dtype == np.uint8
    Kn = out["intrinsics"]
    assert Kn.dtype == np.float64 and Kn.shape == (3, 3)
    np.testing.assert_allclose((Kn @ x)[:2] / x[2], expect, rtol=0, atol=1e-9 * (1 + np.abs(uv).max()))
    assert obs["cameras"]["c"]["rgb"] is rgb and obs["cameras"]["c"]["intrinsics"] is K  # inputs untouched


def test_resize_observation_keeps_the_blob_under_its_point():
    img = np.zeros((40, 60, 3), np.uint8)
    img[20:22, 30:32] = 255  # a 2x2 block centred at (u, v) = (30.5, 20.5)
    K = np.array([[50.0, 0, 29.5], [0, 50.0, 19.5], [0, 0, 1]])
    obs = {"cameras": {"c": {"rgb": img, "intrinsics": K, "extrinsics": np.eye(4), "model": "pinhole", "distortion": None}},
           "robots": {}}
    out = resize_observation(obs, (20, 30))
    small = out["cameras"]["c"]["rgb"][..., 0].astype(float)
    assert small.shape == (20, 30)
    vv, uu = np.mgrid[:20, :30]
    centroid = np.array([(small * uu).sum(), (small * vv).sum()]) / small.sum()
    Kr = out["cameras"]["c"]["intrinsics"]
    x = np.linalg.solve(K, [30.5, 20.5, 1.0])
    np.testing.assert_allclose((Kr @ x)[:2], centroid, atol=1e-6)
    with pytest.raises(ValueError, match="exceeds the image size"):
        center_crop_observation(obs, (41, 5))
    with pytest.raises(TypeError, match="size: expected"):
        center_crop_observation(obs, "big")
    with pytest.raises(ValueError, match="obs_step: expected an observation dict"):
        resize_observation({"robots": {}}, 4)


# ------------------------------------------------------------------------------------------
# global frame: moving the world moves every pose of a sample and nothing else
# ------------------------------------------------------------------------------------------


def _sample_from_poses(tmp_dir, cam_poses, eef_poses, target_poses, rgb):
    """Write one episode with these world-frame poses (SE3[T] each) and return sample 3's geometry."""
    from geotok.groups import SE3

    T = cam_poses.shape[0]
    K = np.array([[40.0, 0.0, (W - 1) / 2], [0.0, 41.0, (H - 1) / 2], [0.0, 0.0, 1.0]])
    p, q = eef_poses.to_pos_quat_wxyz()
    tp, tq = target_poses.to_pos_quat_wxyz()
    ep = Episode(
        {"front": CameraStream(rgb=rgb, intrinsics=np.tile(K, (T, 1, 1)), extrinsics=cam_poses.as_matrix().double().numpy())},
        {"robot0": RobotStream(eef_pos=p.double().numpy(), eef_quat_wxyz=q.double().numpy(), gripper=np.zeros((T, 2)))},
        {"robot0": ActionStream(target_pos=tp.double().numpy(), target_quat_wxyz=tq.double().numpy(), gripper=np.ones((T, 1)))},
    )
    root = tmp_dir / f"ds{len(list(tmp_dir.iterdir()))}"
    DatasetWriter(root).add_episode(ep)
    torch.manual_seed(0)
    s = SequenceDataset(root, obs_steps=2, action_steps=4, crop=(24, 24), train=True)[3]
    cam = s["obs"]["cameras"]["front"]
    rob, act = s["obs"]["robots"]["robot0"], s["action"]["robot0"]
    return (
        SE3.from_matrix(cam["extrinsics"].double(), validate=False),
        SE3.from_pos_quat_wxyz(rob["eef_pos"].double(), rob["eef_quat_wxyz"].double(), validate=False),
        SE3.from_pos_quat_wxyz(act["target_pos"].double(), act["target_quat_wxyz"].double(), validate=False),
        cam["rgb"].double(),
        cam["intrinsics"].double(),
    )


def test_sampler_commutes_with_a_global_transform(tmp_path_factory):
    """f(g . episode) = g . f(episode): poses move by g, images and intrinsics (crops included) do not."""
    testing = pytest.importorskip("geotok.testing")
    strategies = testing.strategies
    from geotok.groups import SE3

    T = 8
    rgb = np.random.default_rng(0).integers(0, 256, (T, H, W, 3), dtype=np.uint8)
    tmp_dir = tmp_path_factory.mktemp("equiv")

    @settings(max_examples=15)
    @given(g=strategies.se3_elements(), poses=strategies.se3_elements(batch_shape=(3, T), max_translation=10.0))
    def check(g, poses):
        def fn(cams, eefs, targets):
            return _sample_from_poses(tmp_dir, cams, eefs, targets, rgb)

        move = testing.left_multiply_poses
        testing.assert_equivariant(
            fn, (poses[0], poses[1], poses[2]), (move, move, move),
            (move, move, move, testing.invariant, testing.invariant),
            g=g, atol=1e-5, rtol=1e-5,  # samples are float32
        )

    check()
