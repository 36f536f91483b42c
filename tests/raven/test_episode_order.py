"""Training takes a dataset's episodes in key order, not in the order parallel writers finished them.

``raven.sim.collect`` numbers episodes as its workers finish, so the file ``episode_000000.h5`` holds a different
seed from one collection to the next. Before :meth:`EpisodeDataset.canonical_order`, "the first N episodes"
(``data.max_episodes``), the train/validation split and the sample order followed those numbers: two
collections of the same seeds trained two different runs (the demo's validation error at step 0 differed).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from raven.config import preset
from raven.data import DatasetWriter, EpisodeDataset
from raven.training import build_datasets
from test_data_format import make_episode


def write_in_order(root: Path, keys: list[str | None]) -> Path:
    """One episode per key, written in the given order; an episode's content follows from its key alone."""
    writer = DatasetWriter(root, {"task": "Lift"}, compression=None)
    for key in keys:
        seed = int(key.split(":")[1]) if key and key.startswith("seed:") else 99
        episode = make_episode(T=6 + seed % 3, H=8, W=8, seed=seed)
        if key is not None:
            episode.metadata["episode_key"] = key
        writer.add_episode(episode)
    return root


def test_canonical_order_is_natural_key_order_then_index(tmp_path):
    keys = ["seed:10", "seed:2", None, "seed:1", "demo:a"]
    ds = EpisodeDataset(write_in_order(tmp_path / "ds", keys))
    assert ds.episode_keys == keys
    assert [ds.episode_keys[i] for i in ds.canonical_order()] == ["demo:a", "seed:1", "seed:2", "seed:10", None]


def test_episode_keys_are_read_from_the_files_when_meta_json_does_not_list_them(tmp_path):
    root = write_in_order(tmp_path / "ds", ["seed:3", "seed:1"])
    meta = root / "meta.json"
    content = json.loads(meta.read_text())
    content["episodes"] = []  # an index written before the episodes (or by an older writer)
    meta.write_text(json.dumps(content))
    ds = EpisodeDataset(root)
    assert ds.episode_keys == ["seed:3", "seed:1"]
    assert ds.canonical_order() == [1, 0]


@pytest.mark.parametrize("max_episodes", [0, 4])
def test_the_same_demonstrations_written_in_another_order_train_the_same_run(tmp_path, max_episodes):
    keys = [f"seed:{s}" for s in range(7)]
    shuffled = ["seed:5", "seed:0", "seed:3", "seed:6", "seed:1", "seed:4", "seed:2"]
    splits = []
    for name, order in (("in-order", keys), ("shuffled", shuffled)):
        cfg = preset("cpu-small")
        cfg.data.dataset = str(write_in_order(tmp_path / name, order))
        cfg.data.max_episodes = max_episodes
        cfg.data.val_fraction = 0.3
        cfg.model.crop_size = (8, 8)
        train, val = build_datasets(cfg)
        ds = train.episodes_dataset
        splits.append(([ds.episode_keys[e] for e in train.episodes], [ds.episode_keys[e] for e in val.episodes],
                       train.episode_lengths.tolist()))
    assert splits[0] == splits[1]
    used = splits[0][0] + splits[0][1]
    assert sorted(used, key=lambda k: int(k.split(":")[1])) == keys[: max_episodes or None]
