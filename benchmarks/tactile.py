"""Throughput of the tactile feature pipeline, one thread. Prints one JSON object.

    python benchmarks/tactile.py [--seconds 2]

- ``depth_moments_fps``: depth images per second through :func:`depth_moments`, batches of 256
  images of 64x64 (torch, CPU). Target >= 5000.
- ``flow_fps``: frames per second of marker tracking (Lucas-Kanade from the previous frame) plus
  flow entropy, 120x160 grey frames with a 12 px marker grid under growing shear. Target >= 500.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import cv2
import numpy as np
import torch

from torchrl_airl.tactile import TactileFeatureExtractor, depth_moments
from torchrl_airl.tactile.synthetic import marker_grid, render_markers, shear_field


def rate(fn, items_per_call: int, seconds: float) -> float:
    fn()  # warm-up
    calls, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        fn()
        calls += 1
    return calls * items_per_call / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0, help="time per measurement")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)

    depth = torch.rand(256, 64, 64)
    depth_fps = rate(lambda: depth_moments(depth), 256, args.seconds)

    size = (120, 160)
    centres = marker_grid(*size, 12.0)
    frames = [
        render_markers(*size, centres + shear_field(centres, (a, 0.3 * a), (80, 60), 30.0))
        for a in np.linspace(0.0, 4.0, 40)
    ]
    extractor = TactileFeatureExtractor(features=("h_x", "h_y"))

    def flow_sequence():
        extractor.reset(frames[0])
        for frame in frames:
            extractor(rgb=frame)

    flow_fps = rate(flow_sequence, len(frames), args.seconds)
    print(
        json.dumps(
            {
                "depth_moments_fps": round(depth_fps, 1),
                "flow_fps": round(flow_fps, 1),
                "markers": len(centres),
                "threads": 1,
                "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
                "torch": torch.__version__,
                "opencv": cv2.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
