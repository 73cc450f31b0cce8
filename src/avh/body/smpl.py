"""SMPL from the user's own files, with linear blend skinning in torch (no ``smplx`` at runtime).

The model file is SMPL's ``.pkl`` (read by :mod:`avh.body.safe_pickle`, no chumpy needed) or an ``.npz``
with the same arrays: ``v_template`` (V, 3), ``shapedirs`` (V, 3, S), ``posedirs`` (V, 3, 207),
``J_regressor`` (24, V), ``weights`` (V, 24), ``kintree_table`` (2, 24) and ``f`` (F, 3). The UV layout
is an OBJ in ``smpl_uv.obj`` style (``vt`` lines, ``f v/vt ...`` faces over the model's vertices).

Forward follows :mod:`avh.body.base`: the body is shaped and posed with zero global orientation, at the
model's origin (SMPL's own output for zero ``global_orient`` and ``transl``), then placed in the world by
``s · R · v + t``, the rotation being about the origin. SMPL-native parameters (a ``root_orient`` about
the pelvis joint plus ``trans``, as AMASS stores them) convert with :meth:`SMPLBody.origin_translation`.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np
import roma
import torch

from avh.body.base import BodyOutput, apply_global, check_pose
from avh.body.safe_pickle import load_pickle
from avh.errors import AvhError

SMPL_JOINT_NAMES = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
]
SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)
N_JOINTS = len(SMPL_JOINT_NAMES)
N_POSE_FEATURES = 9 * (N_JOINTS - 1)
MODEL_KEYS = ("v_template", "shapedirs", "posedirs", "J_regressor", "weights", "kintree_table", "f")

MODEL_ENV = "AVH_SMPL_MODEL"
UV_ENV = "AVH_SMPL_UV"
_WHERE = "SMPL's files are obtained from https://smpl.is.tue.mpg.de (registration required)"


class SMPLBody:
    """SMPL as a :class:`~avh.body.base.BodyModel`.

    ``model_path`` and ``uv_path`` default to the environment variables ``AVH_SMPL_MODEL`` and
    ``AVH_SMPL_UV``. ``num_betas`` shape components are used (the first ones of the file's).
    """

    name = "smpl"
    up_axis = "y"

    def __init__(
        self,
        model_path: str | os.PathLike | None = None,
        uv_path: str | os.PathLike | None = None,
        *,
        num_betas: int = 10,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        model_file = _resolve(
            model_path,
            MODEL_ENV,
            "SMPL model file (SMPL_NEUTRAL.pkl, or an .npz of the same arrays)",
            "--model-path",
        )
        uv_file = _resolve(
            uv_path, UV_ENV, "SMPL UV layout OBJ (smpl_uv.obj, from SMPL's UV download)", "--uv-path"
        )
        arrays = _check_model(_read_model(model_file), model_file)
        n_shape = arrays["shapedirs"].shape[2]
        if not 1 <= num_betas <= n_shape:
            raise AvhError(f"{model_file}: num_betas must be between 1 and {n_shape}, got {num_betas}")

        self.dtype = dtype
        self.shape_dim = num_betas
        self.faces = arrays["f"]
        self.uv, self.uv_faces = read_uv_obj(uv_file, self.faces)
        self.joint_names = list(SMPL_JOINT_NAMES)
        self.smpl_names = list(SMPL_JOINT_NAMES)
        self.joint_parents = np.array(SMPL_PARENTS, dtype=np.int64)
        self.skinning_weights = arrays["weights"].astype(np.float32)
        self.valid_faces = np.ones(len(self.faces), dtype=bool)

        n_vertices = arrays["v_template"].shape[0]
        j_regressor = arrays["J_regressor"]
        shapedirs = arrays["shapedirs"][:, :, :num_betas]
        self._v_template = torch.as_tensor(arrays["v_template"], dtype=dtype)
        self._shapedirs = torch.as_tensor(shapedirs, dtype=dtype)
        self._posedirs = torch.as_tensor(
            arrays["posedirs"].reshape(n_vertices * 3, N_POSE_FEATURES).T, dtype=dtype
        )
        self._weights = torch.as_tensor(arrays["weights"], dtype=dtype)
        # Joints are regressed from the shaped rest mesh, so regress the template and the shape basis once.
        self._j_template = torch.as_tensor(j_regressor @ arrays["v_template"], dtype=dtype)
        self._j_shapedirs = torch.as_tensor(np.einsum("jv,vcb->jcb", j_regressor, shapedirs), dtype=dtype)
        self._rows: list[torch.Tensor] | None = None

    @property
    def pose_joints(self) -> list[str]:
        """SMPL's 23 non-root joints."""
        return self.joint_names[1:]

    @property
    def n_vertices(self) -> int:
        return self._v_template.shape[0]

    def default_shape(self) -> torch.Tensor:
        """Zero betas: SMPL's mean shape."""
        return torch.zeros(self.shape_dim, dtype=self.dtype)

    def forward(
        self,
        pose: torch.Tensor,
        shape: torch.Tensor | None = None,
        global_rotation: torch.Tensor | None = None,
        translation: torch.Tensor | None = None,
        scale: torch.Tensor | float | None = None,
    ) -> BodyOutput:
        """Pose (B, 23, 3) axis-angle; betas (shape_dim,) or (B, shape_dim); global rotation about the
        origin and translation (B, 3); scale a float or (B,). Vertices (B, V, 3), joints (B, 24, 3)."""
        pose, rot, trans, scale = check_pose(
            torch.as_tensor(pose, dtype=self.dtype), N_JOINTS - 1, global_rotation, translation, scale
        )
        batch = pose.shape[0]
        betas = self._batched_betas(shape, batch)
        v_shaped = self._v_template + torch.einsum("vcb,nb->nvc", self._shapedirs, betas)
        rest_joints = self._rest_joints(betas)

        rotmats = roma.rotvec_to_rotmat(pose)  # (B, 23, 3, 3)
        eye = torch.eye(3, dtype=self.dtype)
        pose_feature = (rotmats - eye).reshape(batch, N_POSE_FEATURES)
        v_posed = v_shaped + (pose_feature @ self._posedirs).reshape(batch, -1, 3)

        joint_rot, joint_pos, skin_trans = _chain(rotmats, rest_joints)
        vert_rot = torch.einsum("vj,bjik->bvik", self._weights, joint_rot)
        vert_trans = torch.einsum("vj,bji->bvi", self._weights, skin_trans)
        vertices = torch.einsum("bvik,bvk->bvi", vert_rot, v_posed) + vert_trans
        world_vertices = apply_global(vertices, rot, trans, scale)
        return BodyOutput(vertices=world_vertices, joints=apply_global(joint_pos, rot, trans, scale))

    def pose_jacobian(
        self, pose: torch.Tensor, shape: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Root-frame vertices (V, 3) of ``forward(pose, shape)`` for one (23, 3) pose, and their exact
        Jacobian (V, 3, 69) with respect to the pose's axis-angle values: the kinematic chain
        differentiated in forward mode, the skinning and the pose blend shapes (each joint's 9 features
        depend on its own rotation only) by the chain rule, instead of posing the mesh once per value."""
        values = torch.as_tensor(pose, dtype=self.dtype).reshape(-1)
        if values.numel() != 3 * (N_JOINTS - 1):
            raise AvhError(f"SMPL pose must have shape ({N_JOINTS - 1}, 3), got {tuple(pose.shape)}")
        betas = self._batched_betas(shape, 1)
        v_shaped = self._v_template + torch.einsum("vcb,b->vc", self._shapedirs, betas[0])
        rest_joints = self._rest_joints(betas)

        def kinematics(flat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            rotmats = roma.rotvec_to_rotmat(flat.reshape(1, -1, 3))
            joint_rot, _, skin_trans = _chain(rotmats, rest_joints)
            return joint_rot[0], skin_trans[0], rotmats[0]

        rot, trans, rotmats = kinematics(values)
        d_rot, d_trans, d_rotmats = torch.func.jacfwd(kinematics)(values)  # (24,3,3,P) (24,3,P) (23,3,3,P)
        n, p = self.n_vertices, values.numel()
        feature = (rotmats - torch.eye(3, dtype=self.dtype)).reshape(-1)
        v_posed = v_shaped + (feature @ self._posedirs).reshape(n, 3)
        # joint k's 9 features depend on its own 3 values only: one (9, 3) block per joint
        blocks = torch.stack([d_rotmats[k].reshape(9, p)[:, 3 * k : 3 * k + 3] for k in range(N_JOINTS - 1)])
        d_posed = torch.einsum("kmx,kmc->xkc", self._posedirs.reshape(N_JOINTS - 1, 9, -1), blocks)
        vert_rot = (self._weights @ rot.reshape(N_JOINTS, 9)).reshape(n, 3, 3)
        vertices = torch.einsum("vik,vk->vi", vert_rot, v_posed) + self._weights @ trans
        jacobian = torch.einsum("vik,vkp->vip", vert_rot, d_posed.reshape(n, 3, p))
        for joint, rows in enumerate(self._joint_rows()):  # the skinning's part, joint by joint
            if len(rows):
                moved = torch.einsum("ikp,vk->vip", d_rot[joint], v_posed[rows]) + d_trans[joint]
                jacobian[rows] += self._weights[rows, joint, None, None] * moved
        return vertices, jacobian

    def _joint_rows(self) -> list[torch.Tensor]:
        """Each joint's skinned vertices (nonzero weight), found once."""
        if self._rows is None:
            self._rows = [torch.nonzero(self._weights[:, j]).squeeze(1) for j in range(N_JOINTS)]
        return self._rows

    def origin_translation(
        self, betas: torch.Tensor | None, root_orient: torch.Tensor, trans: torch.Tensor
    ) -> torch.Tensor:
        """Translation (B, 3) that places the body as SMPL-native ``root_orient`` (a rotation about the
        shaped rest pelvis J0) and ``trans`` do, with ``root_orient`` as the global rotation about the
        origin: ``t = trans + J0 - R J0``. ``betas`` (shape_dim,) or (B, shape_dim), or None for zero."""
        root_orient = torch.as_tensor(root_orient, dtype=self.dtype)
        trans = torch.as_tensor(trans, dtype=self.dtype)
        if root_orient.ndim != 2 or root_orient.shape[1] != 3 or trans.shape != root_orient.shape:
            raise AvhError(
                f"root_orient and trans must both have shape (B, 3), got {tuple(root_orient.shape)} "
                f"and {tuple(trans.shape)}"
            )
        pelvis = self._rest_joints(self._batched_betas(betas, root_orient.shape[0]))[:, 0]
        rotated = torch.einsum("bij,bj->bi", roma.rotvec_to_rotmat(root_orient), pelvis)
        return trans + pelvis - rotated

    def _batched_betas(self, shape: torch.Tensor | None, batch: int) -> torch.Tensor:
        if shape is None:
            return torch.zeros(batch, self.shape_dim, dtype=self.dtype)
        shape = torch.as_tensor(shape, dtype=self.dtype)
        if shape.shape == (self.shape_dim,):
            return shape.expand(batch, -1)
        if shape.shape != (batch, self.shape_dim):
            raise AvhError(
                f"shape (betas) must have shape ({self.shape_dim},) or ({batch}, {self.shape_dim}), "
                f"got {tuple(shape.shape)}"
            )
        return shape

    def _rest_joints(self, betas: torch.Tensor) -> torch.Tensor:
        """(B, 24, 3) joints of the shaped rest mesh."""
        return self._j_template + torch.einsum("jcb,nb->njc", self._j_shapedirs, betas)


def _chain(
    rotmats: torch.Tensor, rest_joints: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The kinematic chain of (B, 23, 3, 3) joint rotations on (B, 24, 3) rest joints: each joint's world
    rotation (B, 24, 3, 3) and position (B, 24, 3), the root at rest, and the skinning translations
    (B, 24, 3) that, with those rotations, map rest positions to posed ones: p → R p + (x − R j)."""
    batch = rotmats.shape[0]
    chain_rot = [torch.eye(3, dtype=rotmats.dtype).expand(batch, 3, 3)]
    chain_pos = [rest_joints[:, 0]]
    for joint in range(1, N_JOINTS):
        parent = SMPL_PARENTS[joint]
        bone = rest_joints[:, joint] - rest_joints[:, parent]
        chain_pos.append(chain_pos[parent] + torch.einsum("bij,bj->bi", chain_rot[parent], bone))
        chain_rot.append(chain_rot[parent] @ rotmats[:, joint - 1])
    joint_rot = torch.stack(chain_rot, dim=1)
    joint_pos = torch.stack(chain_pos, dim=1)
    return joint_rot, joint_pos, joint_pos - torch.einsum("bjik,bjk->bji", joint_rot, rest_joints)


def _resolve(path: str | os.PathLike | None, env: str, what: str, option: str) -> Path:
    """The given path, else the environment variable's; an AvhError saying what is needed otherwise."""
    how = f"{_WHERE}; pass it with {option} or the environment variable {env}"
    origin = ""
    if path is None and os.environ.get(env):
        path, origin = os.environ[env], f" (from {env})"
    if path is None:
        raise AvhError(f"no {what} given. {how}")
    path = Path(path).expanduser()
    if not path.is_file():
        raise AvhError(f"{what} not found: {path}{origin}. {how}")
    return path


def _read_model(path: Path) -> dict:
    if path.suffix == ".pkl":
        data = load_pickle(path)
        if not isinstance(data, dict):
            raise AvhError(f"{path}: not an SMPL model: the pickle holds a {type(data).__name__}, not a dict")
        return data
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as npz:
                return {key: npz[key] for key in MODEL_KEYS if key in npz.files}
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise AvhError(f"{path}: not a readable .npz of SMPL's arrays ({exc})") from None
    raise AvhError(f"{path}: an SMPL model must be a .pkl or an .npz file")


def _check_model(data: dict, path: Path) -> dict[str, np.ndarray]:
    """Check the arrays' presence, types and shapes; float64 arrays and int64 faces."""
    missing = [key for key in MODEL_KEYS if key not in data]
    if missing:
        raise AvhError(f"{path}: not an SMPL model: missing {', '.join(missing)}")
    try:
        arrays = {key: np.asarray(data[key], dtype=np.float64) for key in MODEL_KEYS}
    except (TypeError, ValueError) as exc:
        raise AvhError(f"{path}: not an SMPL model: non-numeric arrays ({exc})") from None
    template = arrays["v_template"]
    n_vertices = template.shape[0] if template.ndim == 2 and template.shape[1] == 3 else 0
    if n_vertices == 0:
        raise AvhError(f"{path}: not an SMPL model: v_template has shape {template.shape}, expected (V, 3)")
    if arrays["posedirs"].size == n_vertices * 3 * N_POSE_FEATURES:
        arrays["posedirs"] = arrays["posedirs"].reshape(n_vertices, 3, N_POSE_FEATURES)
    expected: dict[str, tuple[int | str, ...]] = {
        "shapedirs": ("V", 3, "S"),
        "posedirs": ("V", 3, N_POSE_FEATURES),
        "J_regressor": (N_JOINTS, "V"),
        "weights": ("V", N_JOINTS),
        "kintree_table": (2, N_JOINTS),
        "f": ("F", 3),
    }
    for key, shape in expected.items():
        actual = arrays[key].shape
        wanted = tuple(n_vertices if n == "V" else n for n in shape)
        if (
            len(actual) != len(wanted)
            or 0 in actual
            or any(isinstance(m, int) and n != m for n, m in zip(actual, wanted, strict=True))
        ):
            raise AvhError(
                f"{path}: not an SMPL model: {key} has shape {actual}, expected "
                f"({', '.join(map(str, shape))}) with V = {n_vertices} vertices"
            )
    if not all(np.isfinite(arrays[key]).all() for key in MODEL_KEYS):
        raise AvhError(f"{path}: not an SMPL model: it contains NaN or infinite values")
    faces = arrays["f"]
    if (faces != np.round(faces)).any() or faces.min() < 0 or faces.max() >= n_vertices:
        raise AvhError(f"{path}: not an SMPL model: f must hold vertex indices in [0, {n_vertices})")
    arrays["f"] = faces.astype(np.int64)
    kintree = arrays["kintree_table"].astype(np.int64)
    if (kintree[1] != np.arange(N_JOINTS)).any() or tuple(kintree[0, 1:]) != SMPL_PARENTS[1:]:
        raise AvhError(f"{path}: not an SMPL model: kintree_table is not SMPL's 24-joint skeleton")
    if not np.allclose(arrays["weights"].sum(axis=1), 1.0, atol=1e-3):
        raise AvhError(f"{path}: not an SMPL model: the skinning weights' rows do not sum to 1")
    return arrays


def read_uv_obj(path: str | os.PathLike, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Read a UV layout OBJ over ``faces``: ``uv`` (T, 2) float32 and ``uv_faces`` (F, 3) int64.

    Each ``f`` line must be a triangle of ``v/vt`` (or ``v/vt/vn``) corners whose vertex indices are the
    model's ``faces``, in order.
    """
    path = Path(path)
    uv: list[list[float]] = []
    obj_faces: list[list[int]] = []
    uv_faces: list[list[int]] = []
    n_positions = 0
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise AvhError(f"{path}: cannot read the UV layout OBJ ({exc})") from None
    for number, line in enumerate(lines, start=1):
        fields = line.split()
        if not fields:
            continue
        try:
            if fields[0] == "v":
                n_positions += 1
            elif fields[0] == "vt":
                uv.append([float(fields[1]), float(fields[2])])
            elif fields[0] == "f":
                if len(fields) != 4:
                    raise ValueError(f"a face with {len(fields) - 1} corners, expected triangles")
                corners = [field.split("/") for field in fields[1:]]
                if any(len(corner) < 2 or not corner[1] for corner in corners):
                    raise ValueError("a face corner without a texture coordinate (expected v/vt)")
                obj_faces.append([_obj_index(int(c[0]), n_positions) for c in corners])
                uv_faces.append([_obj_index(int(c[1]), len(uv)) for c in corners])
        except (ValueError, IndexError) as exc:
            raise AvhError(f"{path}, line {number}: not a UV layout OBJ ({exc})") from None
    uv_array = np.array(uv, dtype=np.float32).reshape(-1, 2)
    uv_faces_array = np.array(uv_faces, dtype=np.int64).reshape(-1, 3)
    obj_faces_array = np.array(obj_faces, dtype=np.int64).reshape(-1, 3)
    if len(uv_faces_array) == 0:
        raise AvhError(f"{path}: the UV layout OBJ has no faces")
    if uv_faces_array.min() < 0 or uv_faces_array.max() >= len(uv_array):
        raise AvhError(f"{path}: the UV layout OBJ's faces index texture coordinates that do not exist")
    if obj_faces_array.shape != faces.shape or (obj_faces_array != faces).any():
        raise AvhError(
            f"{path}: the UV layout's faces ({len(obj_faces_array)}) are not the SMPL model's faces "
            f"({len(faces)}): the OBJ belongs to another mesh or vertex order"
        )
    return uv_array, uv_faces_array


def _obj_index(index: int, count: int) -> int:
    """OBJ's 1-based (or negative, relative) index to a 0-based one."""
    if index == 0:
        raise ValueError("index 0 (OBJ indices start at 1)")
    return index - 1 if index > 0 else count + index
