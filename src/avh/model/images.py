"""Image-space quality: the avatar each predictor makes and the truth, rendered from a ring of cameras.

The measure the field reports (Animatable Gaussians, POP: PSNR and SSIM of rendered images), and the
only one a real capture has: it does not depend on the UV parametrisation. For each pose the truth (a
:class:`~avh.render.raycast.Surface`: on a synthetic capture its true textured surface in the pose, on a
real one the held-out scan in its fitted pose) and the avatar of each predictor (the body in the pose plus
the predicted displacement, coloured by the predicted texture: :func:`avh.body.avatar_mesh.build_avatar`)
are ray-cast in the pose's root frame from ``cameras`` cameras evenly around the body (azimuth 0 in
front), raised ``ELEVATION`` degrees (about chest height at the distance that frames the body), all at
one distance: the nearest at which every camera has the whole truth in frame. The images are shaded by
a light at the camera (:func:`~avh.render.raycast.render_views`), so the geometry shows as well as the
texture, on a white background.

Per predictor, pooled over the cameras and the poses:

- PSNR (dB) of RGB in [0, 1] over the pixels inside the union of the two silhouettes (a pixel that only
  one of them covers compares the body with the background);
- PSNR (dB) over the pixels inside the intersection of the silhouettes: the colour where both show the
  body, without the silhouettes' disagreement (which dominates the first near the outline);
- SSIM (Wang et al. 2004: Gaussian window, σ 1.5; scikit-image's ``structural_similarity``), its
  per-pixel map averaged over the three channels and over the union's pixels;
- silhouette IoU: Σ intersection / Σ union.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from avh.body.avatar_mesh import avatar_layout, build_avatar
from avh.body.base import BodyModel
from avh.body.fit import FrameFit, posed_root
from avh.render.raycast import Rig, Surface, render_views, ring_cameras, textured

if TYPE_CHECKING:
    from avh.model.evaluate import Predictor

ELEVATION = 5.0
"""Degrees the ring of cameras looks down at the body's centre from."""
ASPECT = 0.75
"""Width / height of the images (portrait: a standing body)."""
SUMS = ("squared", "squared_inside", "ssim", "intersection", "union")
SSIM_REACH = 12
"""Pixels beyond which no pixel changes the SSIM map (its Gaussian window reaches 3.5 σ = 5.25, and
scikit-image's edge handling is on the image's border, so a crop twice that far from its pixels is safe)."""
"""What one pose adds up per predictor (:func:`tally`); any set of poses pools by summing them."""


@dataclass
class ImageScores:
    """One predictor's image-space quality over a set of poses (module docstring)."""

    psnr_db: float
    ssim: float
    iou: float
    psnr_inside_db: float = math.nan
    """PSNR inside the silhouettes' intersection (NaN in records made before it was measured)."""


@dataclass
class ImageSet:
    """The image-space quality of each predictor on one set of poses."""

    poses: int
    scores: dict[str, ImageScores]

    @classmethod
    def from_record(cls, record: Mapping) -> ImageSet:
        """Read back from the JSON ``metrics.json`` holds (:func:`dataclasses.asdict`)."""
        scores = {name: ImageScores(**values) for name, values in record["scores"].items()}
        return cls(int(record["poses"]), scores)


@dataclass
class ImageEvaluation:
    """``metrics.json``'s ``images``: how the images were made and each set of poses' scores."""

    truth: str
    """What the avatars are compared with: 'true surface' (synthetic captures) or 'scans'."""
    cameras: int
    height: int
    width: int
    seconds_per_pose: float
    """Rendering and scoring the truth and every predictor's avatar from the whole ring."""
    sets: dict[str, ImageSet]
    """'held_out' (frames away from training) and, on a synthetic capture, 'novel', 'within_reach' and
    'beyond_reach' (novel poses split as the map metrics split them)."""
    picture: str | None = None
    """The picture file (in the run folder) of the first pose from the first camera: truth | model |
    nearest frame | mean maps."""

    @classmethod
    def from_record(cls, record: Mapping) -> ImageEvaluation:
        """Read back from the JSON ``metrics.json`` holds (:func:`dataclasses.asdict`)."""
        sets = {name: ImageSet.from_record(s) for name, s in record["sets"].items()}
        return cls(**{**record, "sets": sets})


def ring(truth: Surface, up_axis: str, cameras: int, height: int) -> Rig:
    """The ring of ``cameras`` cameras around ``truth`` (module docstring), images ``height`` pixels."""
    azimuths = [360.0 * k / cameras for k in range(cameras)]
    width = round(height * ASPECT)
    return Rig.of(ring_cameras(truth.vertices, up_axis, azimuths, ELEVATION, width=width, height=height))


def ssim_sum(image: np.ndarray, reference: np.ndarray, inside: np.ndarray) -> float:
    """The sum over the pixels ``inside`` (H, W) of the SSIM map of an (H, W, 3) image in [0, 1] against
    ``reference``, averaged over the channels: computed on the box around ``inside`` (with the window's
    reach to spare, so the values are those of the whole image)."""
    from skimage.metrics import structural_similarity

    if not inside.any():
        return 0.0
    rows, cols = np.flatnonzero(inside.any(1)), np.flatnonzero(inside.any(0))
    top, left = max(rows[0] - SSIM_REACH, 0), max(cols[0] - SSIM_REACH, 0)
    box = np.s_[top : rows[-1] + SSIM_REACH + 1, left : cols[-1] + SSIM_REACH + 1]
    _, full = structural_similarity(
        image[box],
        reference[box],
        data_range=1.0,
        channel_axis=-1,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        full=True,
    )
    return float(full.mean(-1)[inside[box]].sum())


def tally(view: tuple[np.ndarray, np.ndarray], truth: tuple[np.ndarray, np.ndarray]) -> dict[str, float]:
    """The sums (``SUMS``) of one pose's (images, silhouettes) from every camera against the truth's."""
    (image, mask), (true_image, true_mask) = view, truth
    union, both = mask | true_mask, mask & true_mask
    return {
        "squared": float(np.square(image - true_image)[union].sum()),
        "squared_inside": float(np.square(image - true_image)[both].sum()),
        "ssim": sum(ssim_sum(*views) for views in zip(image, true_image, union, strict=True)),
        "intersection": float(both.sum()),
        "union": float(union.sum()),
    }


def pooled(sums: Iterable[Mapping[str, float]]) -> ImageScores:
    """The scores of a set of poses from their sums (a pixel in no union counts nowhere)."""
    total = dict.fromkeys(SUMS, 0.0)
    for one in sums:
        for key in SUMS:
            total[key] += one[key]
    mse = total["squared"] / max(3 * total["union"], 1.0)
    inside = total["squared_inside"] / max(3 * total["intersection"], 1.0)
    return ImageScores(
        psnr_db=_psnr(mse),
        ssim=total["ssim"] / max(total["union"], 1.0),
        iou=total["intersection"] / max(total["union"], 1.0),
        psnr_inside_db=_psnr(inside),
    )


def _psnr(mse: float) -> float:
    return 10 * math.log10(1 / mse) if mse > 0 else math.inf


def to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image * 255), 0, 255).astype(np.uint8)


class ImageJudge:
    """Renders the truth and each predictor's avatar of a pose from the ring and adds up their scores."""

    def __init__(
        self,
        body: BodyModel,
        shape: np.ndarray,
        resolution: int,
        predictors: Mapping[str, Predictor],
        cameras: int,
        height: int,
        device: torch.device | str = "cpu",
    ) -> None:
        self.body, self.shape, self.predictors = body, shape, predictors
        self.cameras, self.height, self.width, self.device = cameras, height, round(height * ASPECT), device
        self.layout = avatar_layout(body, resolution)
        self.sums: list[dict[str, dict[str, float]]] = []
        """Per pose judged: predictor → its sums."""
        self.seconds = 0.0
        self.picture: np.ndarray | None = None
        """The first pose from the first camera: truth | each predictor, side by side (uint8)."""

    def judge(self, pose: np.ndarray, truth: Surface) -> None:
        """Render ``truth`` and each predictor's avatar of ``pose`` (J, 3), root frame; keep their sums."""
        start = time.perf_counter()
        rig = ring(truth, self.body.up_axis, self.cameras, self.height)
        true_view = render_views(truth, rig)
        pose = np.asarray(pose, np.float32)
        fit = FrameFit(pose, np.zeros(3, np.float32), np.zeros(3, np.float32))
        posed = posed_root(self.body, self.shape, pose)
        batch = torch.as_tensor(pose[None], device=self.device)
        sums, row = {}, [true_view[0][0]]
        for name, predict in self.predictors.items():
            texture, displacement = (m[0].permute(1, 2, 0).float().cpu().numpy() for m in predict(batch))
            mesh = build_avatar(self.body, self.shape, fit, texture, displacement, self.layout, posed)
            view = render_views(textured(mesh), rig)
            sums[name] = tally(view, true_view)
            row.append(view[0][0])
        self.sums.append(sums)
        if self.picture is None:
            self.picture = to_uint8(np.concatenate(row, axis=1))
        self.seconds += time.perf_counter() - start

    def scores(self, poses: Iterable[int] | None = None) -> ImageSet:
        """The pooled scores of the poses judged (their indices in the order judged; default all)."""
        chosen = range(len(self.sums)) if poses is None else list(poses)
        sums = [self.sums[i] for i in chosen]
        return ImageSet(len(sums), {name: pooled(s[name] for s in sums) for name in self.predictors})
