"""Check a RAVEN dataset's episode files, and quarantine the damaged ones.

Usage::

    python examples/raven/check_dataset.py data/lift            # structure and values of every episode file
    python examples/raven/check_dataset.py data/lift --deep     # also decompress every image chunk
    python examples/raven/check_dataset.py data/lift --repair   # move damaged files to data/lift/quarantine/

Exit status 0 when every file is usable (or was quarantined with ``--repair``), 1 when problems remain,
2 on a usage error. See ``docs/raven/failures.rst``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path, help="dataset directory (with meta.json)")
    parser.add_argument("--deep", action="store_true", help="read and decompress every image (slow; finds damaged bytes)")
    parser.add_argument("--repair", action="store_true", help="move damaged files to quarantine/ and rebuild meta.json")
    args = parser.parse_args(argv)

    from raven.data.check import check_dataset, repair_dataset

    report = (repair_dataset if args.repair else check_dataset)(args.dataset, deep=args.deep)
    print(report.summary())
    if report.problems and not args.repair:
        print(f"to move them out of the way: python {Path(__file__).name} {args.dataset} --repair")
    return 0 if report.ok or (args.repair and len(report.quarantined) == len(report.problems)) else 1


if __name__ == "__main__":
    from raven.cli import run_main

    raise SystemExit(run_main(main))
