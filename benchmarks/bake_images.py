"""Image-space quality of bakes against the truth (issue 17): each baked frame's avatar (the body in its
fit's pose, displaced and coloured by the frame's baked maps) and the true surface in the true pose,
brought into the fit's root frame, rendered from a ring of cameras (:mod:`avh.model.images`).

This measure does not depend on the UV parametrisation: an error that every frame's maps share (a body
point that lies elsewhere on the truth's own layout in every frame alike) counts only as far as it
moves what the images show.

    PYTHONPATH=src python benchmarks/bake_images.py BAKE [BAKE ...] --cameras 8 --height 512

Each BAKE is a bake folder of a synthetic capture (``avh bake``; with ``--align pose`` its ``unaligned/``
folder is one too). One row per bake, pooled over its good frames (and the cameras).
"""

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from avh.bake.maps import read_maps
from avh.bake.stage import BakeResult
from avh.body import load_body
from avh.body.avatar_mesh import avatar_layout, build_avatar
from avh.body.fit import FrameFit
from avh.capture.fits import fit_source
from avh.capture.layout import frame_name, read_capture
from avh.model.images import pooled, ring, tally
from avh.render.raycast import render_views, textured
from avh.storage import read_result
from avh.synthetic.oracle import TruthOracle


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("bakes", type=Path, nargs="+")
    parser.add_argument("--cameras", type=int, default=8)
    parser.add_argument("--height", type=int, default=512)
    args = parser.parse_args()
    print("| bake | fits | frames | PSNR union (dB) | PSNR inside (dB) | SSIM | IoU | s per frame |")
    print("|---|---|---|---|---|---|---|---|")
    oracles: dict[str, TruthOracle] = {}
    for folder in args.bakes:
        result = read_result(folder / "bake.json", BakeResult)
        capture = read_capture(result.capture)
        oracle = oracles.setdefault(result.capture, TruthOracle(capture))
        body = load_body(capture.body_model)
        fits, true_fits = fit_source(capture.root, result.fits), fit_source(capture.root, "true")
        shape = fits.shape()
        layout = avatar_layout(body, result.config["resolution"])
        good = [f for f in result.frames if f not in result.failed]
        start = time.perf_counter()
        sums = []
        for f in good:
            fit, true_fit = fits.fit(f), true_fits.fit(f)
            truth = oracle.surface(true_fit.pose)
            truth = dataclasses.replace(truth, vertices=fit.to_root(true_fit.to_world(truth.vertices)))
            maps = read_maps(folder / "frames" / frame_name(f), layout.resolution)
            texture = maps["texture"].transpose(1, 2, 0).astype(np.float32) / 255
            avatar = build_avatar(
                body,
                shape,
                FrameFit(fit.pose, np.zeros(3, np.float32), np.zeros(3, np.float32)),
                texture,
                maps["displacement"].transpose(1, 2, 0),
                layout,
            )
            rig = ring(truth, body.up_axis, args.cameras, args.height)
            sums.append(tally(render_views(textured(avatar), rig), render_views(truth, rig)))
        s = pooled(sums)
        seconds = (time.perf_counter() - start) / max(len(good), 1)
        print(
            f"| {folder} | {result.fits} | {len(good)} | {s.psnr_db:.2f} | {s.psnr_inside_db:.2f} "
            f"| {s.ssim:.4f} | {s.iou:.4f} | {seconds:.1f} |"
        )


if __name__ == "__main__":
    main()
