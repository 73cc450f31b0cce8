"""ONNX export of a trained network: one file, opset 15 (Unity Sentis imports 7–15), batch size dynamic.

The TorchScript exporter (``dynamo=False``) writes the weights inside the file and folds batch norm; the
graph uses only Flatten, Sin, Cos, Concat, Gemm, Relu, Unsqueeze, Mul, Add, ConvTranspose, Conv and Tanh
(plus Constant and Identity); a ``base="mean"`` network adds Clip, a ``pose="local"`` one MatMul, Transpose
and Reshape, a ``displacement_frame="skinned"`` one Sub, Div, Sqrt, ReduceSum and Gather (:data:`OPS`).
Inputs ``pose`` (B, J, 3) axis-angle; outputs ``texture`` (B, 3, R, R) in [0, 1] and ``displacement``
(B, 3, R, R) in metres.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import torch

from avh import checks
from avh.model.network import AVHNet
from avh.storage import atomic_path, output_file

OPSETS = (7, 20)
"""The opsets the export writes: Sin needs 7, torch's TorchScript exporter goes up to 20."""
OPS = frozenset(
    "Flatten Sin Cos Concat Gemm Relu Unsqueeze Mul Add ConvTranspose Conv Tanh Constant Identity Clip "
    "MatMul Transpose Reshape Sub Div Sqrt ReduceSum Gather".split()
)
"""Every ONNX operator an exported network may use (all of them in Unity Sentis and onnxruntime-web)."""


def export_onnx(model: AVHNet, path: str | os.PathLike, opset: int = 15) -> None:
    """Write ``model`` (in eval mode) as a single ONNX file at ``path``, atomically."""
    model = model.eval()
    pose = torch.zeros(1, model.n_joints, 3, device=next(model.parameters()).device)
    with atomic_path(path) as tmp, warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning)
        # a skinned network's joint parents: constants of the body model, rightly traced as constants
        warnings.filterwarnings("ignore", "Converting a tensor to a Python list", torch.jit.TracerWarning)
        torch.onnx.export(
            model,
            (pose,),
            str(tmp),
            dynamo=False,
            opset_version=opset,
            input_names=["pose"],
            output_names=["texture", "displacement"],
            dynamic_axes={"pose": {0: "batch"}, "texture": {0: "batch"}, "displacement": {0: "batch"}},
            training=torch.onnx.TrainingMode.EVAL,
            do_constant_folding=True,
        )


@dataclass
class ExportConfig:
    """Settings of ``avh export-onnx``."""

    run: Path
    """The run folder written by avh train (its best.pt is exported)."""
    out: Path
    """The ONNX file to write."""
    opset: int = 15
    """ONNX opset (Unity Sentis imports 7-15)."""

    def __post_init__(self) -> None:
        checks.within(self, *OPSETS, "opset")


def run(config: ExportConfig) -> Path:
    """Export the run's best model as one ONNX file; returns its path."""
    from avh.model.train import load_model

    out = output_file(config.out)
    export_onnx(load_model(Path(config.run) / "best.pt"), out, config.opset)
    return out
