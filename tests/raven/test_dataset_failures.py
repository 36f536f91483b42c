"""Datasets refuse bad input clearly and never lose or duplicate data (issue 18, cases 2, 3, 4, 9, 11).

Each test reproduces a failure a user met (a NaN edited into a file, a truncated file, two writers on one
directory, a typo left in meta.json, a garbage meta.json) and checks the clear error or the correct behaviour.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest

from raven.data import DatasetWriter, EpisodeDataset
from raven.data.check import QUARANTINE_DIR, check_dataset, repair_dataset
from raven.errors import DatasetError
from example_scripts import load_script
from test_data_format import make_episode


def _dataset(tmp_path, n=3, **meta):
    root = tmp_path / "ds"
    w = DatasetWriter(root, {"task": "Lift", **meta}, compression=None)
    for i in range(n):
        ep = make_episode(T=6, H=8, W=8, seed=i)
        ep.metadata["episode_key"] = f"seed:{i}"
        w.add_episode(ep)
    return root


@pytest.mark.parametrize("field, index, value, message", [
    ("actions/robot0/gripper", (2, 0), np.nan, r"episode_000001.h5: actions/robot0/gripper: expected finite values"),
    ("robots/robot0/eef_pos", (0, 1), np.inf, r"episode_000001.h5: robots/robot0/eef_pos: expected finite values"),
    ("cameras/front/extrinsics", (3, 0, 3), np.nan, r"episode_000001.h5: cameras/front/extrinsics: expected finite"),
    ("actions/robot0/target_quat_wxyz", (1, 0), 3.0, r"episode_000001.h5: actions/robot0/target_quat_wxyz: expected unit"),
])
def test_a_bad_value_edited_into_a_file_is_named_when_the_dataset_opens(tmp_path, field, index, value, message):
    root = _dataset(tmp_path)
    with h5py.File(root / "episodes" / "episode_000001.h5", "r+") as f:
        f[field][index] = value
    with pytest.raises(DatasetError, match=message):
        EpisodeDataset(root)
    with warnings.catch_warnings(record=True):
        warnings.simplefilter("always")
        ds = EpisodeDataset(root, skip_damaged=True)
    assert len(ds) == 2 and ds.damaged[0][0] == "episodes/episode_000001.h5"
    lazy = EpisodeDataset(root, check=False)  # checked on first open too
    with pytest.raises(DatasetError, match=message):
        lazy.read_low_dim(1)


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])


def test_a_truncated_episode_file_is_named_and_can_be_skipped_or_quarantined(tmp_path):
    root = _dataset(tmp_path)
    _truncate(root / "episodes" / "episode_000002.h5")
    with pytest.raises(DatasetError, match=r"episode_000002.h5: damaged or truncated episode file"):
        EpisodeDataset(root)
    with pytest.warns(UserWarning, match="episode_000002.h5"):
        assert len(EpisodeDataset(root, skip_damaged=True)) == 2
    report = check_dataset(root)
    assert [p.file for p in report.problems] == ["episodes/episode_000002.h5"] and report.checked == 3
    repaired = repair_dataset(root)
    assert repaired.quarantined == ["episodes/episode_000002.h5"]
    assert (root / QUARANTINE_DIR / "episode_000002.h5").exists()  # moved, never deleted
    ds = EpisodeDataset(root)
    assert len(ds) == 2 and ds.meta["num_episodes"] == 2


def test_a_writer_is_not_blocked_by_a_damaged_file_outside_the_index(tmp_path):
    root = _dataset(tmp_path, n=1)
    bad = root / "episodes" / "episode_000001.h5"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)  # overwritten: not in meta.json's index, unreadable
    with pytest.warns(UserWarning, match="episode_000001.h5: damaged episode file left out"):
        w = DatasetWriter(root, {"task": "Lift"}, compression=None)
        assert w.add_episode(make_episode(T=6, H=8, W=8, seed=5)) == 2
    assert len(EpisodeDataset(root, skip_damaged=True)) == 2


def test_damaged_image_bytes_are_found_by_the_deep_check_and_named_when_read(tmp_path):
    root = tmp_path / "ds"
    w = DatasetWriter(root, {"task": "Lift"}, compression="gzip")
    w.add_episode(make_episode(T=4, H=16, W=16, seed=0))
    path = root / "episodes" / "episode_000000.h5"
    with h5py.File(path, "r") as f:
        offset = f["cameras/front/rgb"].id.get_chunk_info(2).byte_offset
    data = bytearray(path.read_bytes())
    data[offset : offset + 64] = b"\xff" * 64  # damage inside the deflate stream of frame 2
    path.write_bytes(bytes(data))
    assert check_dataset(root).ok  # the quick check reads no image
    deep = check_dataset(root, deep=True)
    assert len(deep.problems) == 1 and "cameras/front/rgb at frame 2" in deep.problems[0].reason
    ds = EpisodeDataset(root)
    ds.read_rgb(0, "front", [0, 1])
    with pytest.raises(DatasetError, match=r"episode_000000.h5: damaged image data in cameras/front/rgb"):
        ds.read_rgb(0, "front", [2])


def test_a_failed_run_leaves_no_sticky_typo_in_meta_json(tmp_path):
    root = tmp_path / "ds"
    DatasetWriter(root, {"task": "Lift", "camera_models": {"agentveiw": "pinhole"}})  # typo, then the run failed
    w = DatasetWriter(root, {"task": "Lift", "camera_models": {"front": "pinhole", "wrist": "pinhole"}})
    assert sorted(w.meta["cameras"]) == ["front", "wrist"]
    w.add_episode(make_episode(T=3, H=8, W=8))
    with pytest.raises(ValueError, match="camera_models"):  # with episodes written, a mismatch is still refused
        DatasetWriter(root, {"camera_models": {"agentveiw": "pinhole"}})


def test_meta_json_garbage_and_a_missing_directory_are_named(tmp_path):
    with pytest.raises(DatasetError, match=r"the directory .*nowhere.* does not exist"):
        EpisodeDataset(tmp_path / "nowhere")
    root = _dataset(tmp_path, n=1)
    (root / "meta.json").write_bytes(b"\xff\xfe\x00garbage\x9c")
    with pytest.raises(DatasetError, match=r"meta.json: not valid JSON text"):
        EpisodeDataset(root)


def test_one_episode_per_key_whatever_the_number_of_writers(tmp_path):
    root = _dataset(tmp_path, n=2)
    a = DatasetWriter(root, compression=None)
    b = DatasetWriter(root, compression=None)
    again = make_episode(T=6, H=8, W=8, seed=1)
    again.metadata["episode_key"] = "seed:1"
    assert a.add_episode(again) is None and b.add_episode(again) is None  # already there: nothing written
    assert len(EpisodeDataset(root)) == 2
    assert a.claim("seed:7") and not b.claim("seed:7")  # in flight in a live process
    assert not a.claim("seed:0")  # already in the dataset
    a.release("seed:7")
    assert b.claim("seed:7")
    assert a.episode_keys() == {"seed:0", "seed:1"}


def test_check_dataset_script(tmp_path, capsys):
    from raven.cli import run_main

    script = load_script("check_dataset")
    root = _dataset(tmp_path, n=2)
    _truncate(root / "episodes" / "episode_000000.h5")
    assert run_main(script.main, [str(root)]) == 1
    assert "episode_000000.h5: damaged or truncated" in capsys.readouterr().out
    assert run_main(script.main, [str(root), "--repair"]) == 0
    assert "moved to quarantine/" in capsys.readouterr().out
    with pytest.raises(SystemExit) as info:
        run_main(script.main, [str(tmp_path / "missing")])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "does not exist" in err and "Traceback" not in err
