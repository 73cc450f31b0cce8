"""Image-space quality of bakes against the truth (issue 17): each baked frame's avatar (the body in its
fit's pose, displaced and coloured by the frame's baked maps) and the true surface in the true pose,
brought into the fit's root frame, rendered from a ring of cameras (:mod:`avh.model.images`).

This measure does not depend on the UV parametrisation: an error that every frame's maps share (a body
point that lies elsewhere on the truth's own layout in every frame alike) counts only as far as it
moves what the images show. The images are lit from the camera, as ``avh evaluate``'s are, so the
geometry shows too; ``--unlit`` compares the colours alone.

    PYTHONPATH=src python benchmarks/bake_images.py BAKE [BAKE ...] --cameras 8 --height 512 [--unlit]

Each BAKE is a bake folder of a synthetic capture (``avh bake``; with ``--align pose`` its ``unaligned/``
folder is one too). One row per bake, pooled over its frames (and the cameras): those that pass the
paper's quality filter, the frames a dataset trains on (``--frames good``: every frame that did not
fail, a broken scan's too).

A frame's own maps, in its own fit, reproduce its scan whatever the fit: colour c(x) lands at x. What
the fits' errors spoil is the frames' agreement, which the network and the mean maps rely on:
``--texture mean`` dresses each frame's avatar (its own displacement) in the κ-weighted mean texture of
the bake's frames, so that the frames' misalignment shows as a blur.
"""

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from avh.bake.confidence import QUALITY_THRESHOLD
from avh.bake.maps import STATS, read_maps
from avh.bake.stage import BakeResult
from avh.body.avatar_mesh import avatar_layout, build_avatar
from avh.body.fit import FrameFit
from avh.capture.fits import fit_source
from avh.capture.layout import frame_name, read_capture
from avh.model.images import pooled, ring, tally
from avh.render.raycast import render_views, textured
from avh.storage import read_json, read_result
from avh.synthetic.oracle import TruthOracle


def mean_texture(textures: list[np.ndarray], confidences: list[np.ndarray]) -> np.ndarray:
    """(R, R, 3) the κ-weighted mean of the frames' textures (the plain mean where no frame has weight)."""
    colour, weight = np.stack(textures), np.stack(confidences)[..., None]
    total = weight.sum(0)
    weighted = (weight * colour).sum(0) / np.maximum(total, 1e-12)
    return np.where(total > 0, weighted, colour.mean(0)).astype(np.float32)


def kept(frame: Path) -> bool:
    """Whether a baked frame passes the paper's quality filter (its mean κ)."""
    return read_json(frame / STATS)["mean_confidence"] >= QUALITY_THRESHOLD


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("bakes", type=Path, nargs="+")
    parser.add_argument("--cameras", type=int, default=8)
    parser.add_argument("--height", type=int, default=512)
    parser.add_argument("--unlit", action="store_true", help="colour alone: no shading by the geometry")
    parser.add_argument("--texture", choices=["own", "mean"], default="own")
    parser.add_argument("--frames", choices=["kept", "good"], default="kept")
    args = parser.parse_args()
    print("| bake | fits | frames | PSNR union (dB) | PSNR inside (dB) | SSIM | IoU | s per frame |")
    print("|---|---|---|---|---|---|---|---|")
    oracles: dict[str, TruthOracle] = {}
    for folder in args.bakes:
        result = read_result(folder / "bake.json", BakeResult)
        capture = read_capture(result.capture)
        if result.capture not in oracles:  # one generator (and body model) per capture
            oracles[result.capture] = TruthOracle(capture)
        oracle = oracles[result.capture]
        body = oracle.body
        fits, true_fits = fit_source(capture.root, result.fits), fit_source(capture.root, "true")
        shape = fits.shape()
        layout = avatar_layout(body, result.config["resolution"])
        good = [f for f in result.frames if f not in result.failed]
        if args.frames == "kept":
            good = [f for f in good if kept(folder / "frames" / frame_name(f))]
        if not good:  # nothing to render: an empty row, not scores of no pixels
            print(f"| {folder} | {result.fits} | 0 | | | | | |")
            continue
        maps = {f: read_maps(folder / "frames" / frame_name(f), layout.resolution) for f in good}
        textures = {f: m["texture"].transpose(1, 2, 0).astype(np.float32) / 255 for f, m in maps.items()}
        if args.texture == "mean":
            mean = mean_texture([textures[f] for f in good], [maps[f]["confidence"][0] for f in good])
            textures = dict.fromkeys(good, mean)
        start = time.perf_counter()
        sums = []
        for f in good:
            fit, true_fit = fits.fit(f), true_fits.fit(f)
            truth = oracle.surface(true_fit.pose)
            truth = dataclasses.replace(truth, vertices=fit.to_root(true_fit.to_world(truth.vertices)))
            avatar = build_avatar(
                body,
                shape,
                FrameFit(fit.pose, np.zeros(3, np.float32), np.zeros(3, np.float32)),
                textures[f],
                maps[f]["displacement"].transpose(1, 2, 0),
                layout,
            )
            rig = ring(truth, body.up_axis, args.cameras, args.height)
            views = (render_views(surface, rig, lit=not args.unlit) for surface in (textured(avatar), truth))
            sums.append(tally(*views))
        s = pooled(sums)
        seconds = (time.perf_counter() - start) / max(len(good), 1)
        print(
            f"| {folder} | {result.fits} | {len(good)} | {s.psnr_db:.2f} | {s.psnr_inside_db:.2f} "
            f"| {s.ssim:.4f} | {s.iou:.4f} | {seconds:.1f} |"
        )


if __name__ == "__main__":
    main()
