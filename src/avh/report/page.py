"""``avh report``: one self-contained HTML page (images inline, no scripts) of what a run's stages did.

Sections, each shown when its files exist: the capture (contact sheet), the fits (error against the
truth), the bake (frames, failures, quality against the truth), the selection figures, training (curves),
the evaluation tables of ``RUN/metrics.json`` (the maps, and image space with its picture row), a visual
comparison of the avatar with the truth and both baselines in novel poses, the animated poses, and the
real-time package. The run's ``config.json`` leads to its dataset, whose ``bake.json`` leads to the
capture and the fits.
"""

from __future__ import annotations

import base64
import contextlib
import html
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avh import checks
from avh.avatar.animate import beyond_text
from avh.bake.stage import BakeResult, read_unaligned
from avh.capture.ingest import ImportResult
from avh.dataset.index import DatasetIndex, read_index
from avh.errors import AvhError
from avh.model.evaluate import EvaluateResult, farthest_text, novel_source
from avh.model.images import ImageEvaluation, ImageSet
from avh.model.sides import dataset_sides, sides_lines
from avh.model.train import run_dataset
from avh.storage import atomic_path, output_file, read_json, read_result

COMPARED = 3
"""Novel poses the visual comparison shows."""

STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ddd; margin-top: 2em; }
table { border-collapse: collapse; margin: .6em 0 1.2em; } th, td { padding: 3px 10px; text-align: right; }
th:first-child, td:first-child { text-align: left; } tr:nth-child(even) { background: #f6f6f6; }
figure { display: inline-block; margin: 4px; text-align: center; font-size: 12px; vertical-align: top; }
img { max-width: 100%; } .maps img { width: 160px; image-rendering: pixelated; }
"""


def _png_uri(image: np.ndarray | bytes) -> str:
    if isinstance(image, np.ndarray):
        import cv2

        ok, data = cv2.imencode(".png", np.ascontiguousarray(image[..., ::-1]))
        if not ok:
            raise AvhError("could not encode a report image as PNG")
        image = data.tobytes()
    return "data:image/png;base64," + base64.b64encode(image).decode()


class Html(str):
    """Markup the report makes itself, kept as it is; every other string that reaches the page (a path,
    a failure's reason, a name) is escaped."""


@contextlib.contextmanager
def reading(path: Path) -> Iterator[None]:
    """Inside the block, a record of ``path`` that lacks what avh writes raises :class:`AvhError` naming
    it."""
    try:
        yield
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise AvhError(f"{path}: not the record avh writes ({type(exc).__name__}: {exc})") from None


def figure(image: np.ndarray | bytes | Path, caption: str = "") -> str:
    """An inline image with a caption."""
    data = image.read_bytes() if isinstance(image, Path) else image
    cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{_png_uri(data)}" alt="{html.escape(caption)}">{cap}</figure>'


def table(header: list[str], rows: list[list[Any]]) -> str:
    """An HTML table; cells are escaped unless they are the report's own markup (:class:`Html`)."""

    def cell(value: Any, tag: str) -> str:
        return f"<{tag}>{value if isinstance(value, Html) else html.escape(str(value))}</{tag}>"

    head = "".join(cell(h, "th") for h in header)
    body = "".join("<tr>" + "".join(cell(v, "td") for v in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def metrics_table(metrics: dict[str, dict[str, float]]) -> str:
    """Predictors × (PSNR, mm, loss), the best of each column in bold."""
    best_psnr = max(m["psnr_db"] for m in metrics.values())
    best_mm = min(m["displacement_mm"] for m in metrics.values())
    rows = []
    for name, m in metrics.items():
        psnr, mm = f"{m['psnr_db']:.2f}", f"{m['displacement_mm']:.2f}"
        psnr = Html(f"<b>{psnr}</b>") if m["psnr_db"] == best_psnr else psnr
        mm = Html(f"<b>{mm}</b>") if m["displacement_mm"] == best_mm else mm
        rows.append([name.replace("_", " "), psnr, mm, f"{m['loss']:.3e}"])
    return table(["predictor", "texture PSNR (dB)", "displacement error (mm)", "loss"], rows)


IMAGE_SETS = {
    "held_out": "held-out frames",
    "novel": "novel poses",
    "within_reach": "novel, within reach",
    "beyond_reach": "novel, beyond reach",
}
"""The image-space sets of poses, in the order the table shows them, and their names there."""


def images_table(sets: dict[str, ImageSet]) -> str:
    """Sets of poses × predictors: image-space PSNR, SSIM, silhouette IoU and PSNR inside the
    silhouettes' intersection, the best of each set in bold."""
    rows: list[list[Any]] = []
    for key, label in IMAGE_SETS.items():
        if key not in sets:
            continue
        scores = sets[key].scores
        columns = ("psnr_db", "ssim", "iou", "psnr_inside_db")
        best = {column: max(getattr(s, column) for s in scores.values()) for column in columns}
        for name, s in scores.items():
            cells: list[Any] = [f"{label} ({sets[key].poses})", name.replace("_", " ")]
            for column, text in (
                ("psnr_db", f"{s.psnr_db:.2f}"),
                ("ssim", f"{s.ssim:.4f}"),
                ("iou", f"{s.iou:.4f}"),
                ("psnr_inside_db", f"{s.psnr_inside_db:.2f}"),
            ):
                cells.append(Html(f"<b>{text}</b>") if getattr(s, column) == best[column] else text)
            rows.append(cells)
    return table(["poses", "predictor", "PSNR (dB)", "SSIM", "silhouette IoU", "PSNR inside (dB)"], rows)


def images_part(run: Path, record: dict[str, Any]) -> list[str]:
    """The image-space metrics of ``metrics.json``: what was rendered, the table, the picture row."""
    with reading(run / "metrics.json"):
        images = ImageEvaluation.from_record(record)
    truth = (
        "the true surface in the pose" if images.truth == "true surface" else "the scan in its fitted pose"
    )
    parts = [
        _p(
            f"Image space: the avatar of each predictor and the truth ({truth}) rendered from a ring of "
            f"{images.cameras} cameras around the body ({images.width}×{images.height} pixels, lit from the "
            "camera); PSNR and SSIM inside the union of the two silhouettes, and the silhouettes' IoU, "
            f"pooled over the cameras ({images.seconds_per_pose:.1f} s per pose):"
        ),
        images_table(images.sets),
    ]
    if images.picture is not None and (run / images.picture).is_file():
        parts.append(
            figure(run / images.picture, "truth | model | nearest frame | mean maps: first pose, front")
        )
    return parts


def _section(title: str, *parts: str) -> str:
    return f"<h2>{html.escape(title)}</h2>\n" + "\n".join(parts)


def _p(text: str) -> str:
    return f"<p>{html.escape(text)}</p>"


def capture_section(capture_dir: Path) -> str:
    from avh.capture.layout import read_capture

    capture = read_capture(capture_dir)
    broken = sorted(capture.broken_frames)
    parts = [
        _p(
            f"{capture_dir}: {len(capture.frames)} frames, body model {capture.body_model}"
            + (f", broken frames {broken}" if broken else "")
            + (", with ground truth (synthetic)" if capture.has_ground_truth else "")
            + "."
        )
    ]
    if (capture_dir / "import.json").is_file():
        imported = read_result(capture_dir / "import.json", ImportResult)
        skipped = imported.scans_without_fit + imported.fits_without_scan
        note = f"; frames skipped for a missing scan or fit: {skipped}" if skipped else ""
        parts.append(
            _p(
                f"Imported (avh capture import) from {imported.scans} and {imported.fits}, "
                f"world up {imported.world_up}{note}."
            )
        )
    if (capture_dir / "contact_sheet.png").is_file():
        parts.append(figure(capture_dir / "contact_sheet.png", "a few scans of the capture"))
    return _section("Capture", *parts)


def fits_section(fits_dir: Path) -> str:
    from avh.fit.stage import frame_records, truth_means

    records = frame_records(fits_dir)
    if not records:
        return ""
    kept = [r for r in records.values() if not r.get("refined", True)]
    measured = [r for r in records.values() if "residual_before" in r and "residual_after" in r]
    rows: list[list[Any]] = [
        ["frames refined", len(records) - len(kept)],
        ["frames keeping the provided fit", len(kept)],
    ]
    with reading(fits_dir / "stats"):
        if measured:
            before = np.mean([float(r["residual_before"]) for r in measured])
            after = np.mean([float(r["residual_after"]) for r in measured])
            rows.append(["data residual before → after (mean)", f"{before:.3f} → {after:.3f}"])
        truth = truth_means(records.values())
        if truth:
            mm = f"{truth['vertex_error_mean_mm_before']:.1f} → {truth['vertex_error_mean_mm_after']:.1f}"
            deg = f"{truth['joint_angle_error_deg_before']:.2f} → {truth['joint_angle_error_deg_after']:.2f}"
            rows += [["vertex error against the truth, mean (mm)", mm], ["joint angle error (°)", deg]]
    return _section(
        "Fits",
        _p(f"{fits_dir}: the body refined to the scans, one shape for the sequence."),
        table(["", "value"], rows),
    )


def bake_section(dataset: Path, index: DatasetIndex, bake: BakeResult, unaligned: BakeResult | None) -> str:
    """The bake's figures; with the alignment (``unaligned``: the bake before it), before and after."""
    rows: list[list[Any]] = [
        ["frames baked", len(bake.frames)],
        ["mean confidence κ", f"{bake.mean_confidence or 0:.3f}"],
        ["seconds per frame", f"{bake.mean_seconds or 0:.2f}"],
        ["training / validation frames", f"{len(index.train.frames)} / {len(index.val.frames)}"],
    ]
    for name, result in [("before alignment", unaligned), ("", bake)]:
        if result is not None and result.frame_agreement_db is not None:
            label = "the frames' textures agree to (PSNR, dB)" + (f", {name}" if name else "")
            rows.append([label, f"{result.frame_agreement_db:.2f}"])
    aligned = " (photometric pose alignment)" if unaligned is not None else ""
    parts = [
        _p(f"{dataset}: {index.resolution}² maps of the {index.body_model or '?'} body{aligned}."),
        table(["", "value"], rows),
    ]
    if bake.failed:
        parts.append(table(["failed frame", "reason"], [[f, why] for f, why in sorted(bake.failed.items())]))
    if bake.truth:
        bakes = [bake] if unaligned is None or not unaligned.truth else [unaligned, bake]
        header = ["", "value"] if len(bakes) == 1 else ["", "before alignment", "aligned"]
        parts.append(_p("The baked maps against the ground truth:"))
        truth_rows = [[name, *(cell(b.truth) for b in bakes)] for name, cell in _TRUTH_ROWS]
        if all(b.truth_kept for b in bakes):  # the frames that pass the quality filter
            truth_rows += [
                [f"{name}, kept frames", *(cell(b.truth_kept) for b in bakes)] for name, cell in _KEPT_ROWS
            ]
        parts.append(table(header, truth_rows))
        parts.append(truth_error_figures(dataset, bake.frames))
    return _section("Bake", *parts)


def _pair(truth: dict[str, float], first: str, second: str) -> str:
    return f"{truth.get(first, np.nan):.2f} / {truth.get(second, np.nan):.2f}"


_TRUTH_ROWS: list[tuple[str, Callable[[dict[str, float]], str]]] = [
    ("coverage", lambda t: f"{t['coverage']:.1%}"),
    ("texture PSNR, confident texels (dB)", lambda t: f"{t['psnr_confident_db']:.2f}"),
    ("surface error, mean / p95 (mm)", lambda t: _pair(t, "surface_error_mean_mm", "surface_error_p95_mm")),
    (
        "tangential error common to the frames / per frame (mm)",
        lambda t: _pair(t, "common_tangential_mm", "per_frame_tangential_mm"),
    ),
]
"""The rows of the bake's table against the truth: name, and the cell from ``BakeResult.truth``."""
_KEPT_ROWS = _TRUTH_ROWS[:3]
"""The rows repeated for the frames that pass the quality filter (``BakeResult.truth_kept``)."""


def truth_error_figures(folder: Path, frames: list[int]) -> str:
    """UV maps of the bake's mean tangential and normal error against the truth over ``frames`` (their
    ``truth_error.exr``), or nothing if no frame has one."""
    from avh.bake.maps import frame_dir, read_truth_error
    from avh.report.figures import ERROR_SCALE_MM, error_map

    locals_mm = [m for m in (read_truth_error(frame_dir(folder, f)) for f in frames) if m is not None]
    if not locals_mm:
        return ""
    stack = np.stack(locals_mm)
    measured = np.isfinite(stack[..., 0])
    count = np.maximum(measured.sum(axis=0), 1)
    known = measured.any(axis=0)
    tangential = np.where(measured, np.linalg.norm(stack[..., :2], axis=-1), 0.0).sum(axis=0) / count
    normal = np.where(measured, np.abs(stack[..., 2]), 0.0).sum(axis=0) / count
    scale = f"0 (black) to {ERROR_SCALE_MM:g} mm (white), over {len(locals_mm)} frames"
    return (
        _p(f"Where the surface error is, per texel ({scale}):")
        + figure(error_map(tangential, known), "tangential (along the surface)")
        + figure(error_map(normal, known), "normal (depth)")
    )


def training_section(run: Path, dataset: Path, config: dict) -> str:
    from avh.model.train import read_log
    from avh.report.figures import training_curves

    with reading(run / "config.json"):
        model, train = config["model"], config["train"]
        parts = [
            _p(
                f"{run}: {model['resolution']}² maps, fc {model['fc']}, latent {model['latent']}, "
                f"base {model.get('base', 'constant')}, {train['epochs']} epochs at batch "
                f"{train['batch_size']}, learning rate {train['lr']}."
            )
        ]
    if lines := sides_lines(lambda: dataset_sides(dataset)):
        parts.append(
            _p(
                "The training poses show these bends on one side only, or never: a new pose that makes "
                "them lies beyond their reach, whatever its other joints do."
            )
        )
        parts.append(Html("<ul>" + "".join(f"<li>{html.escape(line)}</li>" for line in lines) + "</ul>"))
    log = run / "log.csv"
    if log.is_file():
        rows = read_log(log)
        parts.append(_p(f"{len(rows)} epochs logged, {rows[-1]['seconds']:.0f} s of training."))
        parts.append(figure(training_curves(log)))
    return _section("Training", *parts)


def evaluation_section(evaluation: EvaluateResult, run: Path) -> str:
    parts = [
        _p(f"Validation frames {evaluation.frames}, against their baked maps:"),
        metrics_table(evaluation.metrics),
    ]
    truth = evaluation.truth
    if "metrics" in truth:
        parts += [
            _p(
                f"{len(truth['frames'])} held-out frames (more than {truth['gap']} frames from every "
                "training frame, in poses no training frame has), against the ground truth:"
            ),
            metrics_table(truth["metrics"]),
        ]
    novel = evaluation.novel
    if novel:
        parts += [
            _p(f"{novel['poses']} novel poses ({novel_source(novel)}), against the ground truth:"),
            metrics_table(novel["metrics"]),
        ]
        for key, where in (("within_reach", "within"), ("beyond_reach", "beyond")):
            if key in novel:
                parts += [
                    _p(
                        f"{novel[key]['poses']} of them {where} the training poses' reach "
                        f"({novel['reach']:.3f}){farthest_text(novel[key])}:"
                    ),
                    metrics_table(novel[key]["metrics"]),
                ]
    if evaluation.images:
        parts += images_part(run, evaluation.images)
    return _section("Evaluation", *parts)


def comparison_section(run: Path, dataset: Path, capture_dir: Path, count: int, novel: dict[str, Any]) -> str:
    """``count`` of the evaluation's novel poses (its ``novel`` record: a fresh motion and its seed, or a
    motion file), compared with their truth."""
    from avh.avatar.synthesize import load_run
    from avh.body.motion import MotionOptions, read_motion
    from avh.capture.layout import read_capture
    from avh.model.data import downsample, open_dataset
    from avh.model.evaluate import predictors as evaluate_predictors
    from avh.model.reach import pose_distances, pose_reach
    from avh.model.truth import novel_dataset
    from avh.report.figures import ERROR_SCALE_MM, comparison

    title = "The avatar against the truth"
    if "motion" in novel and not Path(novel["motion"]).exists():
        return _section(title, _p(f"{novel['motion']}: the novel poses' motion file is not there any more."))
    loaded = load_run(run)
    train = downsample(open_dataset(dataset).train, loaded.resolution)
    motion = None
    if "motion" in novel:
        motion = read_motion(novel["motion"], MotionOptions(**novel["motion_options"]), loaded.body)
    capture = read_capture(capture_dir)
    truth, _ = novel_dataset(capture, count, loaded.resolution, loaded.shape, novel["seed"], motion=motion)
    distance, reach = pose_distances(train.pose, truth.pose).tolist(), pose_reach(train.pose)
    predictors = {name.replace("_", " "): p for name, p in evaluate_predictors(loaded.model, train).items()}
    parts = [
        _p(
            f"{count} novel poses ({novel_source(novel)}): the avatar (the body in the pose plus the "
            "displacement, with the texture) from the true maps, from the network and from both baselines, "
            "with each one's PSNR and mm on that pose. Below: the true texture map and each predictor's "
            f"displacement error in UV space (black 0, white ≥ {ERROR_SCALE_MM:.0f} mm)."
        )
    ]
    for k, (renders, maps) in enumerate(comparison(loaded, predictors, truth)):
        where = "within" if distance[k] <= reach else "beyond"
        parts.append(
            f"<h3>pose {k + 1}: {distance[k]:.3f} from the nearest training pose ({where} the reach, "
            f"{reach:.3f})</h3><div>"
            + "".join(figure(p.image, p.caption) for p in renders)
            + '</div><div class="maps">'
            + "".join(figure(p.image, p.caption) for p in maps)
            + "</div>"
        )
    return _section(title, *parts)


def animation_section(animation: Path) -> str:
    summary = read_json(animation / "animate.json")
    with reading(animation / "animate.json"):
        previews = [(name, Path(p["preview"])) for name, p in summary["poses"].items() if "preview" in p]
        beyond = beyond_text(summary.get("beyond_reach", {}), len(summary["poses"]))
        parts = [
            _p(
                f"{animation}: {len(summary['poses'])} poses, {summary['vertices']} vertices each "
                f"(subdivision {summary['subdivision_levels']}), {summary['seconds']:.1f} s."
                + (f" {beyond}" if beyond else "")
            )
        ]
    parts += [figure(path, name) for name, path in previews if path.is_file()]
    return _section("Animated poses", *parts)


def package_section(avatar: Path) -> str:
    spec = read_json(avatar / "avatar.json")
    files = [[p.name, f"{p.stat().st_size / 1e6:.2f} MB"] for p in sorted(avatar.iterdir()) if p.is_file()]
    with reading(avatar / "avatar.json"):
        text = (
            f"{avatar}: the network as ONNX (opset {spec['onnx']['opset']}), the skinned body "
            f"({spec['body']['vertices']} vertices, {spec['body']['influences']} weights each) and "
            "avatar.json, which says how an engine drives them."
        )
    return _section("Real-time package", _p(text), table(["file", "size"], files))


@dataclass
class ReportConfig:
    """Settings of ``avh report``."""

    run: Path
    """The run folder written by avh train (and avh evaluate)."""
    out: Path | None = None
    """The HTML file (default RUN/report.html)."""
    figures: Path | None = None
    """A folder of selection figures (avh select --figures)."""
    animation: Path | None = None
    """A folder written by avh animate."""
    avatar: Path | None = None
    """A folder written by avh export-avatar."""
    compared: int = COMPARED
    """Novel poses shown against the truth (synthetic captures)."""

    def __post_init__(self) -> None:
        checks.at_least(self, 0, "compared")


def run(config: ReportConfig) -> Path:
    """Write the report of ``config.run`` (module docstring); returns its path."""
    run, figures, animation, avatar, compared = (
        Path(config.run),
        config.figures,
        config.animation,
        config.avatar,
        config.compared,
    )
    if not (run / "config.json").is_file():
        raise AvhError(f"{run}: not a run folder (no config.json)")
    path = output_file(Path(config.out) if config.out is not None else run / "report.html")
    for name, folder in (("--figures", figures), ("--animation", animation), ("--avatar", avatar)):
        if folder is not None and not Path(folder).is_dir():
            raise AvhError(f"{name} {folder}: folder not found")
    config_record = read_json(run / "config.json")
    dataset = run_dataset(run)
    index = read_index(dataset)
    bake = read_result(dataset / "bake.json", BakeResult) if (dataset / "bake.json").is_file() else None
    unaligned = read_unaligned(dataset) if bake is not None else None
    capture_dir = Path(index.capture) if index.capture else None
    parts = [
        f"<h1>avh report: {html.escape(str(run))}</h1>",
        _p(f"Written {time.strftime('%Y-%m-%d %H:%M')} by avh report."),
    ]
    if capture_dir is not None and capture_dir.is_dir():
        parts.append(capture_section(capture_dir))
    fitted = unaligned or bake  # the aligned fits' folder holds no refinement records
    if fitted is not None and Path(fitted.fits).is_dir():
        parts.append(fits_section(Path(fitted.fits)))
    if bake is not None:
        parts.append(bake_section(dataset, index, bake, unaligned))
    if figures is not None:
        pngs = sorted(Path(figures).glob("*.png"))
        parts.append(_section("Selection", *(figure(p, p.stem.replace("_", " ")) for p in pngs)))
    parts.append(training_section(run, dataset, config_record))
    metrics = run / "metrics.json"
    if not metrics.is_file():
        parts.append(_section("Evaluation", _p(f"no {metrics}: run `avh evaluate {run}`.")))
    else:
        evaluation = read_result(metrics, EvaluateResult)
        parts.append(evaluation_section(evaluation, run))
        if evaluation.novel and compared > 0 and capture_dir is not None:
            parts.append(comparison_section(run, dataset, capture_dir, compared, evaluation.novel))
    if animation is not None:
        parts.append(animation_section(Path(animation)))
    if avatar is not None:
        parts.append(package_section(Path(avatar)))
    page = (
        f"<!doctype html>\n<html><head><meta charset='utf-8'><title>avh report</title><style>{STYLE}</style>"
    )
    page += "</head><body>\n" + "\n".join(p for p in parts if p) + "\n</body></html>\n"
    with atomic_path(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    return path
