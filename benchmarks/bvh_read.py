"""BVH read + retarget: a long clip read, retargeted onto SMPL's joints and onto anny (``avh animate --motion
walk.bvh`` before the network runs). The clip is the real studio BVH of tests/data/bvhtoolbox (19 joints,
455 frames at 30 fps) repeated to ``--frames`` frames; anny is built before the clock starts.

    PYTHONPATH=src python benchmarks/bvh_read.py [--frames 3000] [--repeat 3]

Prints one JSON line: the frames, the best and each run's seconds for the read (parse + retarget onto
SMPL) and for the whole (+ retarget onto anny).
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
import time
from pathlib import Path

from avh.body import load_body
from avh.body.motion import read_motion
from avh.body.retarget import body_motion

SOURCE = Path(__file__).resolve().parents[1] / "tests" / "data" / "bvhtoolbox" / "test_mocapbank.bvh"


def long_clip(path: Path, frames: int) -> Path:
    """``SOURCE`` with its frames repeated (and cut) to ``frames``, written to ``path``."""
    head, _, tail = SOURCE.read_text().partition("MOTION")
    rows = [row for row in re.split(r"\r?\n", tail.split("Frame Time:", 1)[1])[1:] if row.strip()]
    frame_time = tail.split("Frame Time:", 1)[1].split()[0]
    body = "\n".join((rows * (frames // len(rows) + 1))[:frames])
    path.write_text(f"{head}MOTION\nFrames: {frames}\nFrame Time: {frame_time}\n{body}\n")
    return path


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    body = load_body("anny")
    with tempfile.TemporaryDirectory() as tmp:
        clip = long_clip(Path(tmp) / "long.bvh", args.frames)
        read_times, total_times = [], []
        for _ in range(args.repeat):
            start = time.perf_counter()
            motion = read_motion(clip, body=body)
            read_times.append(time.perf_counter() - start)
            fits = body_motion(motion, body)
            total_times.append(time.perf_counter() - start)
        assert fits.n_frames == args.frames
    print(
        json.dumps(
            {
                "frames": args.frames,
                "read_s": round(min(read_times), 3),
                "read_and_retarget_s": round(min(total_times), 3),
                "runs_s": [round(t, 3) for t in total_times],
            }
        )
    )


if __name__ == "__main__":
    main()
