"""Runs refuse bad input clearly (issue 18, cases 1, 2 and 11): a changed dataset or config is not resumed
silently, a finished run says so, a non-finite loss stops training naming the step and the episodes, damaged
checkpoints fall back to the previous one, and step counts that would do nothing are refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from raven.checkpoint import list_checkpoints
from raven.config import preset
from raven.data import SequenceDataset
from raven.errors import NonFiniteLossError, RunMismatchError, UserError
from raven.run_identity import RUN_FILE, config_fingerprint, dataset_fingerprint, decide_run, write_run_record
from raven.synthetic import write_synthetic_dataset
from raven.train_guard import NonFiniteGuard
from raven.training import train
from tiny_models import tiny_run_config

@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("a") / "reach", episodes=2, steps=8, size=32, seed=3)


tiny = tiny_run_config


@pytest.mark.parametrize("field, value", [("steps", 0), ("steps", -5), ("batch_size", 0), ("checkpoint_every", 0)])
def test_step_counts_that_would_do_nothing_are_refused(dataset, tmp_path, field, value):
    cfg = tiny(dataset, tmp_path)
    setattr(cfg.train, field, value)
    with pytest.raises(UserError, match=rf"train.{field}: expected a positive integer, got {value}"):
        train(cfg)
    assert not (tmp_path / "run").exists()


def test_a_run_is_resumed_only_with_its_own_dataset_and_config(dataset, tmp_path, capsys):
    cfg = tiny(dataset, tmp_path, "--train.steps", "2", "--train.checkpoint_every", "1")
    run_dir = train(cfg)
    assert "new run" in capsys.readouterr().out
    record = json.loads((run_dir / RUN_FILE).read_text())
    assert record["status"] == "finished" and record["dataset"]["episodes"] == 2

    # the same command again: finished, said so, nothing trained
    before = sorted(p.name for p in (run_dir / "checkpoints").iterdir())
    train(tiny(dataset, tmp_path, "--train.steps", "2"))
    assert "is finished (2 of 2 steps)" in capsys.readouterr().out
    assert sorted(p.name for p in (run_dir / "checkpoints").iterdir()) == before

    # another dataset under the same folder name elsewhere: refused, naming the dataset
    other = write_synthetic_dataset(tmp_path / "elsewhere" / "reach", episodes=3, steps=8, size=32, seed=9)
    with pytest.raises(RunMismatchError, match="the dataset changed"):
        train(tiny(other, tmp_path, "--train.steps", "3"))
    # a changed config: refused, naming the field
    lr = preset("cpu-small").train.lr
    with pytest.raises(RunMismatchError, match=rf"the config changed: train.lr: {lr:g} -> 0.01\."):
        train(tiny(dataset, tmp_path, "--train.steps", "3", "--train.lr", "0.01"))
    # --new-run: a new directory beside the old one
    assert train(tiny(other, tmp_path, "--train.steps", "1"), run_mode="new") == tmp_path / "run-2"
    assert "new run" in capsys.readouterr().out

    # a damaged newest checkpoint: named, and the previous one resumed
    newest = list_checkpoints(run_dir / "checkpoints")[-1]
    (newest / "training_state.pt").write_bytes(b"not a pickle")
    train(tiny(dataset, tmp_path, "--train.steps", "3"))
    out = capsys.readouterr().out
    assert f"checkpoint {newest} is damaged" in out and "resuming" in out
    assert [p.name for p in list_checkpoints(run_dir / "checkpoints")][-1] == "step_00000003"


def test_decide_run_without_a_record_resumes_as_before(tmp_path):
    d = decide_run(tmp_path / "old", {"train": {}}, None, steps=10, checkpoint_step=4)
    assert d.action == "resume" and "no run.json" in d.message
    assert decide_run(tmp_path / "none", {}, None, steps=10, checkpoint_step=None).action == "new"
    with pytest.raises(UserError, match="mode: expected one of"):
        decide_run(tmp_path, {}, None, steps=1, checkpoint_step=None, mode="sometimes")


def test_fingerprints_ignore_what_may_change_between_commands(dataset, tmp_path):
    a = tiny(dataset, tmp_path).to_dict()
    b = tiny(dataset, tmp_path, "--train.steps", "99", "--train.log_every", "7").to_dict()
    c = tiny(dataset, tmp_path, "--train.seed", "1").to_dict()
    assert config_fingerprint(a) == config_fingerprint(b) != config_fingerprint(c)
    fp = dataset_fingerprint(dataset)
    assert fp["episodes"] == 2 and fp == dataset_fingerprint(dataset)


def _keyed_dataset(root: Path, seeds: list[int], *, steps: dict[int, int] | None = None) -> Path:
    """Episodes keyed ``seed:<s>``, each generated from its own seed, written in the order of ``seeds``."""
    import numpy as np

    from raven.data import DatasetWriter, Episode
    from raven.synthetic import make_episode

    writer = DatasetWriter(root, {"task": "synthetic_reach", "control_freq": 20.0})
    for s in seeds:
        obs, act = make_episode(np.random.default_rng(s), steps=(steps or {}).get(s, 8), size=32)
        writer.add_episode(Episode.from_steps(obs, act, metadata={"episode_key": f"seed:{s}"}))
    return root


def test_the_dataset_digest_is_what_it_holds_not_how_its_files_are_numbered(tmp_path):
    first = dataset_fingerprint(_keyed_dataset(tmp_path / "a", [0, 1, 2]))
    # the same demonstrations finished in another order (two collection workers): other file numbers, same digest
    again = dataset_fingerprint(_keyed_dataset(tmp_path / "b", [2, 0, 1]))
    assert json.loads((tmp_path / "b" / "meta.json").read_text())["episodes"][0]["key"] == "seed:2"
    assert again["digest"] == first["digest"] and again["listing_digest"] != first["listing_digest"]
    # another episode, a changed one (another length) or a missing one: another digest
    assert dataset_fingerprint(_keyed_dataset(tmp_path / "c", [0, 1, 3]))["digest"] != first["digest"]
    assert dataset_fingerprint(_keyed_dataset(tmp_path / "d", [0, 1, 2], steps={1: 9}))["digest"] != first["digest"]
    assert dataset_fingerprint(_keyed_dataset(tmp_path / "e", [0, 1]))["digest"] != first["digest"]
    # an episode file the index does not list counts too
    (tmp_path / "b" / "episodes" / "episode_000007.h5").write_bytes(b"stray")
    assert dataset_fingerprint(tmp_path / "b")["digest"] != first["digest"]


def test_a_run_recorded_on_a_renumbered_copy_resumes_and_an_old_record_is_read_by_its_own_digest(tmp_path):
    cfg = {"train": {}}
    a = dataset_fingerprint(_keyed_dataset(tmp_path / "a", [0, 1, 2]))
    b = dataset_fingerprint(_keyed_dataset(tmp_path / "b", [1, 2, 0]))
    other = dataset_fingerprint(_keyed_dataset(tmp_path / "c", [0, 1, 5]))
    run = tmp_path / "run"
    run.mkdir()
    write_run_record(run, cfg, a, step=4, status="running")
    assert decide_run(run, cfg, b, steps=10, checkpoint_step=4).action == "resume"
    with pytest.raises(RunMismatchError, match="the dataset changed"):
        decide_run(run, cfg, other, steps=10, checkpoint_step=4)
    # a record written before the keyed digest holds only the listing digest: compared with that
    legacy = {"path": a["path"], "episodes": 3, "digest": a["listing_digest"]}
    write_run_record(run, cfg, legacy, step=4, status="running")
    assert decide_run(run, cfg, a, steps=10, checkpoint_step=4).action == "resume"
    with pytest.raises(RunMismatchError, match="the dataset changed"):
        decide_run(run, cfg, b, steps=10, checkpoint_step=4)  # renumbered: the old digest cannot tell


class _PoisonedSet(SequenceDataset):
    """Returns a NaN gripper action for the samples of episode 1 (a value that slipped past every check)."""

    def __getitem__(self, index):
        item = super().__getitem__(index)
        if int(item["episode"]) == 1:
            item["action"]["robot0"]["gripper"][:] = float("nan")
        return item


def test_a_non_finite_loss_stops_training_naming_the_step_and_episodes(dataset, tmp_path):
    cfg = tiny(dataset, tmp_path, "--train.steps", "4", "--train.checkpoint_every", "1")
    kw = dict(obs_steps=cfg.model.n_obs_steps, action_steps=cfg.model.horizon, crop=cfg.model.crop_size)
    poisoned = _PoisonedSet(str(dataset), train=True, **kw)
    with pytest.raises(NonFiniteLossError, match=r"the loss is not finite at step \d+; .*episode_000001.h5 \(t = "):
        train(cfg, train_set=poisoned)
    for ckpt in list_checkpoints(tmp_path / "run" / "checkpoints"):  # what was saved is finite
        from safetensors.torch import load_file

        assert all(torch.isfinite(v).all() for v in load_file(str(ckpt / "model.safetensors")).values())


def test_guard_keeps_the_first_bad_step():
    guard = NonFiniteGuard(torch.device("cpu"), {0: "a.h5", 1: "b.h5"})
    batch = {"episode": torch.tensor([0, 0]), "t": torch.tensor([3, 4])}
    guard.update(torch.tensor(1.0), 1, batch)
    with pytest.raises(NonFiniteLossError, match=r"at step 2; .* a.h5 \(t = 3, 4\)"):
        guard.update(torch.tensor(float("inf")), 2, batch)
    lazy = NonFiniteGuard(torch.device("cpu"), check_every_step=False)  # as on a GPU: the first bad step is kept
    lazy.update(torch.tensor(float("nan")), 5, {"episode": torch.tensor([1]), "t": torch.tensor([0])})
    lazy.update(torch.tensor(float("nan")), 6, {"episode": torch.tensor([0]), "t": torch.tensor([2])})
    with pytest.raises(NonFiniteLossError, match=r"at step 5; .*episodes 1 \(t = 0\)"):
        lazy.check()


def test_a_damaged_deployment_checkpoint_is_named(tmp_path):
    from raven.checkpoint import load_model, save_model
    from raven.config import preset

    cfg = preset("cpu-small")
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    save_model(ckpt, {"w": torch.zeros(2)}, cfg)
    (ckpt / "model.safetensors").write_bytes(b"\x00" * 20)
    with pytest.raises(UserError, match=r"model.safetensors: damaged weights file"):
        load_model(ckpt)
    (ckpt / "config.json").write_bytes(b"\xff\xfe garbage")
    with pytest.raises(UserError, match=r"config.json: damaged or not a RAVEN config"):
        load_model(ckpt)
