"""Command line: the tactile features of every frame of a real recording, as CSV.

Frame ``N`` (default 0) is the no-contact reference::

    python -m torchrl_airl.tactile VIDEO --csv OUT.csv [--reference N] [--plot OUT.png]

installed as the console script ``airl-tactile-features``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from torchrl_airl.tactile.features import ALL_FEATURES
from torchrl_airl.tactile.plots import plot_features
from torchrl_airl.tactile.video import read_video, video_features

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m torchrl_airl.tactile",
        description="Tactile features (mu_x, mu_y, sigma, h_x, h_y, shear_x, shear_y) of every "
        "frame of a recording.",
    )
    parser.add_argument(
        "video", help="video file of a vision-based tactile sensor (e.g. GelSight Mini)"
    )
    parser.add_argument("--csv", required=True, help="output CSV: frame and one column per feature")
    parser.add_argument("--reference", type=int, default=0, help="no-contact reference frame (0)")
    parser.add_argument("--plot", help="also save a PNG plot of the features")
    parser.add_argument(
        "--min-sigma",
        type=float,
        default=0.0,
        help="depth sum at or below which a frame counts as no contact (0: any)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    try:
        frames, fps = read_video(args.video)
        rows = video_features(
            frames, reference=args.reference, progress=not args.quiet, min_sigma=args.min_sigma
        )
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out = Path(args.csv)
    out.parent.mkdir(parents=True, exist_ok=True)
    header = "frame," + ",".join(ALL_FEATURES)
    table = np.column_stack([np.arange(len(rows)), rows])
    fmt = ["%d"] + ["%.6g"] * len(ALL_FEATURES)
    np.savetxt(out, table, delimiter=",", header=header, comments="", fmt=fmt)
    if args.plot:
        plot_features(rows, args.plot, fps, title=Path(args.video).name)
    print(f"wrote {len(rows)} frames to {out}" + (f" and {args.plot}" if args.plot else ""))
    return 0
