"""A training-time budget (``train.max_minutes``): the run stops when it is spent, the cosine decay reaches 0
with it, a resumed run goes on counting the seconds of the commands before, and a spent run is finished."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
import torch

from raven.checkpoint import list_checkpoints
from raven.config import preset
from raven.errors import UserError
from raven.run_identity import RUN_FILE, check_train_config, decide_run, mark_finished, write_run_record
from raven.synthetic import write_synthetic_dataset
from raven.training import TrainingClock, cosine_with_warmup, train
from tiny_models import tiny_run_config

# the tiny run, logging every step, one checkpoint at the end
BUDGET_RUN = ["--train.log_every", "1", "--train.checkpoint_every", "100000", "--train.keep_checkpoints", "0"]

pytestmark = pytest.mark.usefixtures("one_thread")  # tests/raven/conftest.py


class FakeTime:
    """A clock the test moves by hand."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_clock_counts_from_the_resumed_seconds_and_spends_its_budget():
    now = FakeTime()
    clock = TrainingClock(budget_seconds=60.0, spent=15.0, now=now)
    assert clock.fraction == pytest.approx(0.25) and not clock.out_of_time
    assert clock.seconds() == 15.0  # not started: set-up is not training
    clock.start()
    now.t += 30.0
    clock.tick()
    assert clock.seconds() == pytest.approx(45.0) and clock.fraction == pytest.approx(0.75)
    now.t += 20.0
    clock.tick()
    assert clock.fraction == 1.0 and clock.out_of_time
    clock.resume(10.0)
    assert clock.fraction == pytest.approx(10.0 / 60.0)


def test_clock_without_a_budget_never_runs_out():
    now = FakeTime()
    clock = TrainingClock(0.0, now=now)
    clock.start()
    now.t += 1e6
    clock.tick()
    assert clock.fraction == 0.0 and not clock.out_of_time and clock.seconds() == pytest.approx(1e6)


def _learning_rates(clock: TrainingClock, now: FakeTime, warmup: int, total: int, steps: int, seconds: float) -> list[float]:
    """The rate of each of ``steps`` optimiser steps, each taking ``seconds`` on ``now``, as the loop orders them."""
    p = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.AdamW([p], lr=1.0)
    sched = cosine_with_warmup(opt, warmup_steps=warmup, total_steps=total, clock=clock)
    clock.start()
    lrs = []
    for _ in range(steps):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        now.t += seconds
        clock.tick()
        sched.step()
    return lrs + [opt.param_groups[0]["lr"]]


def test_cosine_decay_follows_the_budget_when_it_runs_out_before_the_steps():
    now = FakeTime()
    # 10 s per step: the 100 s budget is spent at step 10, far from a million steps
    lrs = _learning_rates(TrainingClock(budget_seconds=100.0, now=now), now, warmup=2, total=1_000_000, steps=12, seconds=10.0)
    assert lrs[0] == pytest.approx(0.5) and lrs[1] == pytest.approx(1.0)  # the warm-up stays in steps
    assert lrs[5] == pytest.approx(0.5 * (1 + math.cos(math.pi * 0.5)))  # 50 s of 100 spent
    assert lrs[10] == pytest.approx(0.0, abs=1e-12)
    assert all(b <= a + 1e-12 for a, b in zip(lrs[1:], lrs[2:]))


def test_cosine_decay_follows_the_steps_when_they_run_out_first():
    now = FakeTime()
    lrs = _learning_rates(TrainingClock(budget_seconds=1e9, now=now), now, warmup=0, total=10, steps=5, seconds=1.0)
    assert lrs[-1] == pytest.approx(0.5)


@pytest.mark.parametrize("bad", [-1.0, float("nan"), float("inf"), True, "45"])
def test_a_bad_budget_is_refused_by_name(bad):
    cfg = preset("cpu-small")
    cfg.train.max_minutes = bad
    with pytest.raises(UserError, match="train.max_minutes"):
        check_train_config(cfg.train)


def test_a_run_whose_budget_was_spent_is_finished_until_the_budget_is_raised(tmp_path):
    config = {"train": {"max_minutes": 1.0}}
    write_run_record(tmp_path, config, None, step=0, status="running")
    mark_finished(tmp_path, 37, train_seconds=60.2, stopped="time")
    record = json.loads((tmp_path / RUN_FILE).read_text())
    assert record["stopped"] == "time" and record["train_seconds"] == pytest.approx(60.2)
    finished = decide_run(tmp_path, config, None, steps=1000, checkpoint_step=37, max_minutes=1.0)
    assert finished.action == "finished" and "train.max_minutes" in finished.message
    raised = decide_run(tmp_path, {"train": {"max_minutes": 2.0}}, None, steps=1000, checkpoint_step=37, max_minutes=2.0)
    assert raised.action == "resume"  # the budget is volatile: raising it goes on with the same run
    # a budget not spent (a killed run, or one stopped at its steps before) is resumed
    assert decide_run(tmp_path, config, None, steps=1000, checkpoint_step=20, max_minutes=1.0).action == "resume"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("budget") / "reach", episodes=2, steps=8, size=32, seed=3)


def tiny(dataset: Path, runs: Path, *extra: str):
    return tiny_run_config(dataset, runs, *BUDGET_RUN, *extra)


def _rows(run_dir: Path) -> list[dict[str, str]]:
    with open(run_dir / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_training_stops_when_its_minutes_are_spent_and_resumes_counting(dataset, tmp_path, capsys):
    budget = 0.01  # 0.6 s: a few steps of the tiny model, never the 100000
    run_dir = train(tiny(dataset, tmp_path, "--train.steps", "100000", "--train.max_minutes", str(budget)))
    record = json.loads((run_dir / RUN_FILE).read_text())
    assert record["status"] == "finished" and record["stopped"] == "time"
    first = record["step"]
    assert 1 <= first < 100000 and record["train_seconds"] >= 60 * budget
    assert [c.name for c in list_checkpoints(run_dir / "checkpoints")] == [f"step_{first:08d}"]  # the final one
    assert "spent at step" in capsys.readouterr().out
    rows = _rows(run_dir)
    assert float(rows[-1]["lr"]) == pytest.approx(0.0, abs=1e-12)  # the decay ended with the budget
    # the same command: finished, nothing trained
    train(tiny(dataset, tmp_path, "--train.steps", "100000", "--train.max_minutes", str(budget)))
    assert json.loads((run_dir / RUN_FILE).read_text())["step"] == first
    assert "was spent" in capsys.readouterr().out
    # a raised budget goes on from the checkpoint, counting the seconds already trained
    spent = record["train_seconds"]
    raised = 3 * spent / 60  # a slow step overshoots the budget: raise it from what was spent
    train(tiny(dataset, tmp_path, "--train.steps", "100000", "--train.max_minutes", str(raised)))
    record = json.loads((run_dir / RUN_FILE).read_text())
    assert record["step"] > first and record["train_seconds"] >= 60 * raised
    seconds = [float(r["seconds"]) for r in _rows(run_dir)]
    assert seconds == sorted(seconds)  # no restart at 0 after the resume
    at_first = [float(r["seconds"]) for r in _rows(run_dir) if int(r["step"]) == first]
    after = [float(r["seconds"]) for r in _rows(run_dir) if int(r["step"]) > first]
    assert at_first and min(after) >= at_first[0] >= 60 * budget


def test_without_a_budget_the_run_stops_at_its_steps(dataset, tmp_path):
    run_dir = train(tiny(dataset, tmp_path, "--train.steps", "3"))
    record = json.loads((run_dir / RUN_FILE).read_text())
    assert record["step"] == 3 and record["stopped"] == "steps" and record["train_seconds"] > 0
