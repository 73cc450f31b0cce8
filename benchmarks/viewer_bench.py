"""Speed of the browser viewer: the network in headless Chromium (onnxruntime-web, wasm, 2 threads)
against Python onnxruntime (2 threads) on the same machine, and the viewer's frame rate.

    PYTHONPATH=src python benchmarks/viewer_bench.py [--configs cpu,paper] [--runs 10] [--seconds 5]
        [--query "&threads=1&proxy=0"]

Per config (``cpu``: the demo's network, 256², fc 16, latent 128; ``paper``: 1024², fc 32, latent 1024)
a package of random weights (speed does not depend on them) with a 50-frame clip is written to a
temporary folder and served by ``avh view``'s server; ``viewer/test/bench.mjs`` drives the page. The frame
rate is Chromium's requestAnimationFrame rate, WebGL on SwiftShader (no GPU), 640×720, with the avatar
still and with the clip playing (the network runs for each new clip frame, the render loop goes on).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from avh.avatar.package import PackageConfig
from avh.avatar.package import run as write_package
from avh.avatar.synthesize import Run
from avh.body.anny import AnnyBody
from avh.body.fit import FrameFit
from avh.capture.layout import write_fit
from avh.config import stage_config
from avh.model.frames import skinning_image
from avh.model.network import AVHNet, ModelConfig
from avh.viewer import VIEWER_DIR, make_server, serving

SHAPE = np.array([0.3, 0.5, 0.5, 0.6, 0.5, 0.5])


def package(root: Path, preset: str, body: AnnyBody) -> Path:
    """A package of a random network of ``preset``'s configuration, with a 50-frame clip of smooth random
    poses."""
    config = stage_config(ModelConfig, "model", preset)
    torch.manual_seed(0)
    model = AVHNet.from_config(config).eval()
    if config.displacement_frame == "skinned":  # the frames' ops in the graph, as the demo's network has
        weights = torch.from_numpy(skinning_image(body, config.resolution))
        model.set_skinning(weights, torch.as_tensor(body.joint_parents, dtype=torch.int64))
    phases = np.random.default_rng(0).uniform(0, 2 * np.pi, (23, 3))
    for f in range(50):
        pose = 0.3 * np.sin(2 * np.pi * f / 50 + phases)
        write_fit(root / "fits" / f"{f:06d}.json", FrameFit(pose, np.zeros(3), np.zeros(3)))
    write_package(
        PackageConfig(root / "run", root / "package", motion=root / "fits"),
        Run(root / "run", model, body, SHAPE, np.zeros((1, config.n_joints, 3))),  # untrained: the rest pose
    )
    return root / "package"


def python_ms(onnx: Path, runs: int) -> list[float]:
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    session = ort.InferenceSession(str(onnx), options, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(1)
    times = []
    for i in range(runs + 1):  # one warm-up, as in the browser
        pose = rng.uniform(-0.5, 0.5, (1, 23, 3)).astype(np.float32)
        start = time.perf_counter()
        session.run(None, {"pose": pose})
        if i:
            times.append((time.perf_counter() - start) * 1e3)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", default="cpu,paper", help="presets whose network size to measure")
    parser.add_argument("--runs", type=int, default=10, help="network runs per measurement")
    parser.add_argument("--seconds", type=float, default=5.0, help="seconds per frame-rate measurement")
    parser.add_argument("--query", default="", help="viewer URL parameters to add, e.g. '&threads=1'")
    args = parser.parse_args()
    body = AnnyBody()
    print(f"load average {os.getloadavg()[0]:.1f} before")
    for preset in args.configs.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            pkg = package(Path(tmp), preset, body)
            size = (pkg / "avatar.onnx").stat().st_size / 1e6
            seconds = time.perf_counter() - start
            print(f"{preset}: package written in {seconds:.1f} s (avatar.onnx {size:.1f} MB)")
            runs = args.runs if preset != "paper" else min(args.runs, 3)
            python = python_ms(pkg / "avatar.onnx", runs)
            with serving(make_server(pkg)) as url:
                command = ["node", "test/bench.mjs", url + args.query, str(runs), str(args.seconds)]
                out = subprocess.run(command, cwd=VIEWER_DIR, capture_output=True, text=True, check=True)
            browser = json.loads(out.stdout.strip().splitlines()[-1])
            ms, playing = browser["inferenceMs"], browser["playing"]
            print(
                f"  {browser['resolution']}² maps: inference median {statistics.median(ms):.1f} ms "
                f"(min {min(ms):.1f}) in Chromium ({browser['ep']}, {browser['threads']} threads) vs "
                f"{statistics.median(python):.1f} ms (min {min(python):.1f}) in Python onnxruntime "
                f"(2 threads), {len(ms)} runs each; frame rate {browser['still']['fps']:.1f} fps still, "
                f"{playing['fps']:.1f} fps playing the clip "
                f"({playing['inferences'] / playing['seconds']:.1f} network runs/s)"
            )
    print(f"load average {os.getloadavg()[0]:.1f} after")


if __name__ == "__main__":
    main()
