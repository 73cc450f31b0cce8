"""What the browser viewer's tests need: Node.js, the viewer's node modules and Chromium. Missing, the
tests skip, unless ``AVH_REQUIRE_VIEWER=1`` (CI: ``.ci/run``) makes that a failure."""

import os
import shutil
import subprocess

import numpy as np
import pytest
import torch

from avh.avatar.package import PackageConfig
from avh.avatar.package import run as write_package
from avh.avatar.synthesize import Run
from avh.body.fit import FrameFit
from avh.capture.layout import write_fit
from avh.errors import AvhError
from avh.model.frames import skinning_image
from avh.model.locality import pose_mask
from avh.model.network import AVHNet
from avh.viewer import VIEWER_DIR, check_viewer

SHAPE = np.array([0.3, 0.5, 0.5, 0.6, 0.5, 0.5])
CHROMIUM = os.environ.get("AVH_CHROMIUM", "/usr/bin/chromium")
DEV_MODULES = ("playwright-core", "gltf-validator")


def require(ok: object, reason: str) -> None:
    """Skip with ``reason`` unless ``ok``; with ``AVH_REQUIRE_VIEWER=1`` fail instead."""
    if not ok:
        if os.environ.get("AVH_REQUIRE_VIEWER") == "1":
            pytest.fail(f"AVH_REQUIRE_VIEWER=1 but {reason}")
        pytest.skip(reason)


@pytest.fixture(scope="session")
def node() -> str:
    """The node executable (Node.js 20 or newer) with the viewer's modules installed."""
    path = shutil.which("node")
    require(path, "node is not installed: the viewer tests need Node.js >= 20 (then scripts/setup.sh)")
    version = subprocess.run([path, "--version"], capture_output=True, text=True).stdout.strip()
    require(
        int(version.lstrip("v").split(".")[0]) >= 20, f"node {version} is too old: the viewer needs >= 20"
    )
    try:
        check_viewer()
        missing = [m for m in DEV_MODULES if not (VIEWER_DIR / "node_modules" / m / "package.json").is_file()]
        if missing:
            raise AvhError(
                f"{VIEWER_DIR / 'node_modules'} lacks {', '.join(missing)}: run `npm ci --prefix viewer`"
            )
    except AvhError as exc:
        require(False, str(exc))
    return path


@pytest.fixture(scope="session")
def chromium(node) -> str:
    require(
        os.access(CHROMIUM, os.X_OK), f"{CHROMIUM} is missing: apt-get install chromium (scripts/setup.sh)"
    )
    return CHROMIUM


@pytest.fixture(scope="session")
def viewer_run(tmp_path_factory, anny_body) -> Run:
    """A run of random weights at 16² (the viewer's tests compare the browser with Python), its last
    convolutions' weights ×100 so that the maps vary over the texels (mm, not µm): a wrong lookup shows.
    Its pose conditioning is local and its displacement frames skinned (the cpu preset's), whose graph
    has the most operators."""
    torch.manual_seed(0)
    model = AVHNet(
        fc=4, latent=16, resolution=16, hidden=16, pose="local", displacement_frame="skinned"
    ).eval()
    model.set_pose_mask(torch.from_numpy(pose_mask(anny_body, 4, 3)))
    model.set_skinning(
        torch.from_numpy(skinning_image(anny_body, 16)), torch.as_tensor(anny_body.joint_parents)
    )
    with torch.no_grad():
        for decoder in (model.texture, model.displacement):
            [*_, last] = (m for m in decoder.modules() if isinstance(m, torch.nn.Conv2d))
            last.weight.mul_(100)
    return Run(tmp_path_factory.mktemp("viewer_run"), model, anny_body, SHAPE, np.zeros((1, 23, 3)))


@pytest.fixture(scope="session")
def package(tmp_path_factory, viewer_run):
    """The run's avatar package with a 3-frame clip."""
    root = tmp_path_factory.mktemp("viewer")
    rng = np.random.default_rng(11)
    for f in range(3):
        write_fit(
            root / "fits" / f"{f:06d}.json",
            FrameFit(rng.uniform(-0.5, 0.5, (23, 3)), np.zeros(3), np.zeros(3)),
        )
    write_package(PackageConfig(viewer_run.root, root / "package", motion=root / "fits"), viewer_run)
    return root / "package"
