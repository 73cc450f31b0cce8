import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch

from avh.model.export import OPS, export_onnx
from avh.model.network import AVHNet


@pytest.mark.parametrize(
    ("base", "pose", "frame"),
    [
        ("constant", "global", "root"),
        ("mean", "global", "root"),
        ("mean", "local", "root"),
        ("mean", "local", "skinned"),
    ],
)
def test_onnx_matches_torch(tmp_path, base, pose, frame):
    torch.manual_seed(0)
    model = AVHNet(
        n_joints=3, fc=4, latent=16, resolution=16, hidden=16, base=base, pose=pose, displacement_frame=frame
    )
    if pose == "local":
        model.set_pose_mask((torch.rand(16, 3) > 0.5).float())
    if frame == "skinned":  # a root, a chain of two joints and a second child of the root, blended weights
        weights = torch.rand(4, 16, 16)
        model.set_skinning(weights / weights.sum(0), torch.tensor([-1, 0, 1, 0]))
    if base == "mean":
        model.set_base(torch.rand(3, 16, 16), torch.randn(3, 16, 16) * 0.01, torch.rand(1, 16, 16) > 0.3)
        for decoder in (model.texture, model.displacement):  # non-zero offsets
            torch.nn.init.normal_(decoder[-2].weight)
    model.train()
    for _ in range(2):  # give batch norm non-trivial running statistics
        model(torch.randn(4, 3, 3))
    model.eval()
    export_onnx(model, tmp_path / "m.onnx")
    assert [p.name for p in tmp_path.iterdir()] == ["m.onnx"]  # one file, no external data
    graph = onnx.load(str(tmp_path / "m.onnx"))
    assert graph.opset_import[0].version == 15
    assert {node.op_type for node in graph.graph.node} <= OPS  # batch norm folded, nothing else new
    pose = torch.randn(2, 3, 3)
    with torch.no_grad():
        texture, displacement = model(pose)
    session = ort.InferenceSession(str(tmp_path / "m.onnx"), providers=["CPUExecutionProvider"])
    out_texture, out_displacement = session.run(None, {"pose": pose.numpy()})
    np.testing.assert_allclose(out_texture, texture.numpy(), atol=1e-5, rtol=0)
    np.testing.assert_allclose(out_displacement, displacement.numpy(), atol=1e-6, rtol=0)
