"""Convert robomimic / MimicGen HDF5 demonstrations into a RAVEN episode dataset.

Files in robosuite's own demonstration layout (``collect_human_demonstrations.py``) import too;
``--current-model`` replays them on the current robosuite model when their stored XML no longer loads.
Running the command again resumes an interrupted import (demonstrations already imported are skipped).

The source files store no camera parameters: the demonstrations are replayed in robosuite from
their MuJoCo states, the requested cameras are re-rendered with their per-step intrinsics and
extrinsics, and the OSC delta commands become absolute end-effector targets
(see :mod:`raven.data.robomimic_import`).

Example::

    MUJOCO_GL=egl python examples/raven/import_robomimic.py --input lift/ph/image.hdf5 --out data/lift_ph \\
        --cameras agentview robot0_eye_in_hand --height 84 --width 84 --max-episodes 50
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] == "egl":
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--input", required=True, help="robomimic / MimicGen .hdf5 file")
    parser.add_argument("--out", required=True, help="RAVEN dataset directory (created, or appended to)")
    parser.add_argument("--cameras", nargs="+", default=["agentview", "robot0_eye_in_hand"], help="cameras to render")
    parser.add_argument("--height", type=int, default=84)
    parser.add_argument("--width", type=int, default=84)
    parser.add_argument("--max-episodes", type=int, default=None, help="convert at most N demonstrations")
    parser.add_argument("--filter-key", default=None, help="only the demos of mask/<key> (e.g. train, valid)")
    parser.add_argument("--compression", choices=["gzip", "lzf", "none"], default="gzip")
    parser.add_argument("--workers", type=int, default=1, help="parallel processes (each renders on its own)")
    parser.add_argument("--current-model", action="store_true",
                        help="replay on the current robosuite model instead of each demo's stored XML (older files)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)

    from raven.data.robomimic_import import import_robomimic

    summary = import_robomimic(
        args.input,
        args.out,
        cameras=args.cameras,
        height=args.height,
        width=args.width,
        max_episodes=args.max_episodes,
        filter_key=args.filter_key,
        compression=None if args.compression == "none" else args.compression,
        workers=args.workers,
        progress=not args.no_progress,
        use_current_model=args.current_model,
    )
    written = [r for r in summary["reports"] if not r.get("skipped")]
    ok = sum(bool(r["success"]) for r in written)
    print(f"wrote {len(written)} episodes to {args.out} ({ok} successful at their final state); "
          f"{len(summary['skipped'])} demonstrations were already there (skipped)")
    return 0


if __name__ == "__main__":
    from raven.cli import run_main

    raise SystemExit(run_main(main))
