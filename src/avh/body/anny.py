"""``AnnyBody``: the embedded default body model, on the ``anny`` package (Apache-2.0, MakeHuman-based).

Default topology (13,718 vertices, 27,420 triangles, with a UV layout), ``game_engine`` rig, plain
torch linear blend skinning (differentiable, exportable). Z up, metres, front −Y, left +X, A-pose rest
with the feet at z ≈ 0; the model's origin (the root frame) lies on the ground between the feet.

The 23 pose joints carry SMPL's semantics, in SMPL's order (see ``SMPL_TO_ANNY``). SMPL's hand joints
(``left_hand``/``right_hand``, at the knuckles) stand for a common rotation of the four fingers'
proximal bones (index, middle, ring and pinky ``_01``) about their knuckles; the thumbs and the other
finger bones stay at rest. Tongue and eyeballs are separate mesh components: ``valid_faces`` marks
the faces of the skin surface, the only ones whose UV islands are valid texels.

The first construction on a machine builds anny's model data (~60 s, ~800 MB of intermediate files);
avh keeps it in ``$AVH_CACHE_DIR/anny`` (default ``~/.cache/avh/anny``) and prunes it to the compact
file (~50 MB) that later loads read in a fraction of a second.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import warnings
from pathlib import Path

import numpy as np
import roma
import scipy.sparse
import scipy.sparse.csgraph
import torch

from avh.body.base import BodyOutput, apply_global, check_pose
from avh.body.smpl import SMPL_JOINT_NAMES as SMPL_JOINTS
from avh.body.smpl import SMPL_PARENTS
from avh.errors import AvhError

FINGERS = ("index", "middle", "ring", "pinky")
SMPL_TO_ANNY: dict[str, tuple[str, ...]] = {
    "pelvis": ("pelvis",),
    "left_hip": ("thigh_l",),
    "right_hip": ("thigh_r",),
    "spine1": ("spine_01",),
    "spine2": ("spine_02",),
    "spine3": ("spine_03",),
    "left_knee": ("calf_l",),
    "right_knee": ("calf_r",),
    "left_ankle": ("foot_l",),
    "right_ankle": ("foot_r",),
    "left_foot": ("ball_l",),
    "right_foot": ("ball_r",),
    "neck": ("neck_01",),
    "head": ("head",),
    "left_collar": ("clavicle_l",),
    "right_collar": ("clavicle_r",),
    "left_shoulder": ("upperarm_l",),
    "right_shoulder": ("upperarm_r",),
    "left_elbow": ("lowerarm_l",),
    "right_elbow": ("lowerarm_r",),
    "left_wrist": ("hand_l",),
    "right_wrist": ("hand_r",),
    "left_hand": tuple(f"{f}_01_l" for f in FINGERS),
    "right_hand": tuple(f"{f}_01_r" for f in FINGERS),
}
"""The anny bones each SMPL joint rotates. A joint's position is its first bone's head, except the
hand joints, which sit at the middle finger's knuckle."""

PHENOTYPES = ["gender", "age", "muscle", "weight", "height", "proportions"]


def cache_dir() -> Path:
    """Where avh keeps anny's built model data."""
    root = os.environ.get("AVH_CACHE_DIR") or Path.home() / ".cache" / "avh"
    return Path(root) / "anny"


def _build_anny():
    """Construct anny's model, building its cache on first use and pruning it afterwards."""
    import anny.paths

    cache = cache_dir()
    cache.mkdir(parents=True, exist_ok=True)
    anny.paths.set_anny_cache_path(cache)
    first_build = not any(cache.glob("v*/build_compact_model_data_*.safetensors"))
    if first_build:
        logging.getLogger("avh").warning("building anny's model data once in %s (about a minute)", cache)
    # anny and warp print banners and deprecation notes on import; keep the user's terminal clean.
    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        from anny import Anny

        model = Anny(rig="game_engine", topology="anny", skinning_method="lbs")
    for path in cache.glob("v*/*.safetensors"):
        if not path.name.startswith("build_compact_model_data_"):
            path.unlink()  # intermediate data: only the compact file is read on later loads
    return model


class AnnyBody:
    """The anny body model behind the :class:`~avh.body.base.BodyModel` interface."""

    name = "anny"
    up_axis = "z"
    shape_dim = len(PHENOTYPES)

    def __init__(self, dtype: torch.dtype = torch.float32) -> None:
        model = _build_anny().to(dtype)
        model.requires_grad_(False)
        if list(model.phenotype_labels) != PHENOTYPES:
            raise AvhError(f"anny {model.phenotype_labels} phenotypes differ from the expected {PHENOTYPES}")
        self.model = model
        self.dtype = dtype
        bones: list[str] = list(model.bone_labels)
        self.bone_labels = bones
        self.faces = model.faces.numpy().astype(np.int64)
        self.uv = model.texture_coordinates.numpy().astype(np.float32)
        self.uv_faces = model.face_texture_coordinate_indices.numpy().astype(np.int64)
        self.joint_names = [
            SMPL_TO_ANNY[j][0] if not j.endswith("_hand") else f"fingers_{j[0]}" for j in SMPL_JOINTS
        ]
        self.smpl_names = list(SMPL_JOINTS)
        self.joint_parents = np.array(SMPL_PARENTS, dtype=np.int64)
        missing = {b for bs in SMPL_TO_ANNY.values() for b in bs} - set(bones)
        if missing:
            raise AvhError(f"anny's game_engine rig lacks the bones {sorted(missing)}")
        self._pose_bones = [[bones.index(b) for b in SMPL_TO_ANNY[j]] for j in SMPL_JOINTS[1:]]
        self._joint_bones = [bones.index(SMPL_TO_ANNY[j][0]) for j in SMPL_JOINTS]
        for side in "lr":
            self._joint_bones[SMPL_JOINTS.index(f"{'left' if side == 'l' else 'right'}_hand")] = bones.index(
                f"middle_01_{side}"
            )
        self._default_heads: dict[str, np.ndarray] | None = None
        self._rows: list[torch.Tensor] | None = None
        self.skinning_weights = self._fold_weights(model.dense_vertex_bone_weights.numpy())
        self.valid_faces = self._skin_component()

    @property
    def pose_joints(self) -> list[str]:
        return self.joint_names[1:]

    @property
    def n_vertices(self) -> int:
        return int(self.model.template_vertices.shape[0])

    def default_shape(self) -> torch.Tensor:
        """Every phenotype at 0.5: anny's average adult."""
        return torch.full((self.shape_dim,), 0.5, dtype=self.dtype)

    def forward(
        self,
        pose: torch.Tensor,
        shape: torch.Tensor | None = None,
        global_rotation: torch.Tensor | None = None,
        translation: torch.Tensor | None = None,
        scale: torch.Tensor | float | None = None,
    ) -> BodyOutput:
        pose = torch.as_tensor(pose, dtype=self.dtype)
        pose, rot, trans, scl = check_pose(pose, len(SMPL_JOINTS) - 1, global_rotation, translation, scale)
        deltas = self.bone_deltas(pose)
        out = self.model(pose_parameters=deltas, phenotype_kwargs=self._phenotypes(shape, pose.shape[0]))
        joints = out["bone_poses"][:, self._joint_bones, :3, 3]
        return BodyOutput(
            vertices=apply_global(out["vertices"], rot, trans, scl),
            joints=apply_global(joints, rot, trans, scl),
        )

    __call__ = forward

    def bone_deltas(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, 23, 3) axis-angle pose → anny's (B, bones, 4, 4) per-bone deltas (``local-ref``: each
        rotation in world-aligned axes, relative to the parent, about the bone's head)."""
        batch = pose.shape[0]
        rotations = roma.rotvec_to_rotmat(pose)  # (B, 23, 3, 3)
        index = torch.tensor([b for bs in self._pose_bones for b in bs])
        joint = torch.tensor([j for j, bs in enumerate(self._pose_bones) for _ in bs])
        deltas = torch.eye(4, dtype=pose.dtype).repeat(batch, len(self.bone_labels), 1, 1)
        deltas[:, index, :3, :3] = rotations[:, joint]
        return deltas

    def pose_jacobian(
        self, pose: torch.Tensor, shape: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Root-frame vertices (V, 3) of ``forward(pose, shape)`` for one (23, 3) pose, and their exact
        Jacobian (V, 3, 69) with respect to the pose's axis-angle values.

        Linear blend skinning is linear in the bone transforms, v = Σ_b w_b T_b x̄, so ∂v = Σ_b w_b ∂T_b x̄:
        the bones' kinematics (53 transforms) are differentiated in forward mode and contracted with each
        bone's vertices, instead of posing the whole mesh once per pose value."""
        model = self.model
        _, phenotypes, changes, actions = model.get_tensor_inputs(
            None, self._phenotypes(shape, 1), None, None
        )
        rest = model.get_rest_model(
            model._get_phenotype_blendshape_coefficients(phenotypes, changes, actions)
        )
        rest_poses = rest["rest_bone_poses"]

        def transforms(values: torch.Tensor) -> torch.Tensor:
            deltas = self.bone_deltas(values.reshape(1, -1, 3))
            return model.get_bone_transforms(deltas, rest_poses)[0][0, :, :3, :]

        values = torch.as_tensor(pose, dtype=self.dtype).reshape(-1)
        if values.numel() != 3 * (len(SMPL_JOINTS) - 1):
            raise AvhError(f"anny pose must have shape ({len(SMPL_JOINTS) - 1}, 3), got {tuple(pose.shape)}")
        bones = transforms(values)  # (B, 3, 4)
        d_bones = torch.func.jacfwd(transforms)(values)  # (B, 3, 4, P)
        rest_vertices = rest["rest_vertices"][0]
        homogeneous = torch.cat([rest_vertices, torch.ones_like(rest_vertices[:, :1])], dim=1)
        weights = model.dense_vertex_bone_weights
        vertices = torch.einsum("vb,brc,vc->vr", weights, bones, homogeneous)
        jacobian = torch.zeros(len(rest_vertices), 3, values.numel(), dtype=self.dtype)
        for bone, rows in enumerate(self._bone_rows()):
            if len(rows):
                moved = torch.einsum("rcp,vc->vrp", d_bones[bone], homogeneous[rows])
                jacobian[rows] += weights[rows, bone, None, None] * moved
        return vertices, jacobian

    def _bone_rows(self) -> list[torch.Tensor]:
        """Each bone's skinned vertices (nonzero weight), found once."""
        if self._rows is None:
            weights = self.model.dense_vertex_bone_weights
            self._rows = [torch.nonzero(weights[:, b]).squeeze(1) for b in range(weights.shape[1])]
        return self._rows

    def rest_bone_heads(self, shape: torch.Tensor | None = None) -> dict[str, np.ndarray]:
        """Each bone's head at rest (root frame), by bone name (the default shape's computed once)."""
        if shape is None and self._default_heads is not None:
            return {name: head.copy() for name, head in self._default_heads.items()}
        out = self.model(phenotype_kwargs=self._phenotypes(shape, 1))
        heads = dict(zip(self.bone_labels, out["bone_poses"][0, :, :3, 3].numpy(), strict=True))
        if shape is None:
            self._default_heads = {name: head.copy() for name, head in heads.items()}
        return heads

    def _phenotypes(self, shape: torch.Tensor | None, batch: int) -> torch.Tensor:
        if shape is None:
            shape = self.default_shape()
        shape = torch.as_tensor(shape, dtype=self.dtype)
        if shape.ndim == 1:
            shape = shape[None]
        if shape.ndim != 2 or shape.shape[1] != self.shape_dim or shape.shape[0] not in (1, batch):
            raise AvhError(
                f"anny shape must have shape ({self.shape_dim},) or (B, {self.shape_dim}) "
                f"({', '.join(PHENOTYPES)}), got {tuple(shape.shape)}"
            )
        return shape

    def _fold_weights(self, dense: np.ndarray) -> np.ndarray:
        """(V, bones) anny weights → (V, 24) over ``joint_names``: each bone's weight goes to the
        nearest joint at or above it (Root → pelvis, thumbs → wrist, finger bones → fingers)."""
        parents = self.model.bone_parents
        owner: dict[int, int] = {}
        for j, name in enumerate(SMPL_JOINTS):
            for bone in SMPL_TO_ANNY[name]:
                owner[self.bone_labels.index(bone)] = j
        folded = np.zeros((dense.shape[0], len(SMPL_JOINTS)), dtype=np.float32)
        for b in range(len(self.bone_labels)):
            a = b
            while a not in owner and parents[a] >= 0:
                a = int(parents[a])
            folded[:, owner.get(a, 0)] += dense[:, b]
        return folded

    def _skin_component(self) -> np.ndarray:
        """(F,) bool: the faces of the largest connected component (the skin, not tongue or eyes)."""
        n = self.n_vertices
        f = self.faces
        adj = scipy.sparse.coo_matrix((np.ones(f.size), (f.ravel(), np.roll(f, 1, axis=1).ravel())), (n, n))
        _, labels = scipy.sparse.csgraph.connected_components(adj, directed=False)
        largest = np.bincount(labels).argmax()
        return labels[f[:, 0]] == largest
