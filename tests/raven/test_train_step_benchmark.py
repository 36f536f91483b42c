"""The training-step benchmark runs end to end (tiny: one timed step per configuration) and reports every stage."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]


def test_benchmark_reports_every_configuration_and_stage(capsys):
    spec = importlib.util.spec_from_file_location("raven_train_step", ROOT / "benchmarks" / "raven_train_step.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    threads = torch.get_num_threads()
    try:
        results = bench.main(["--batches", "1", "--warmup", "0", "--batch-size", "4", "--threads", "1"])
    finally:
        torch.set_num_threads(threads)
    assert set(results) == set(bench.CONFIGS)
    for stages in results.values():
        assert set(stages) == set(bench.STAGES) and all(v > 0 for v in stages.values())
    out = capsys.readouterr().out
    assert "before" in out and "after" in out and "ratio" in out
