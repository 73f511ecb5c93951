"""Camera and pixel conventions, stated once for the whole project, and the small math built on them.

Conventions (tested in ``tests/test_geometry.py``):

* **Cameras inside the project** are OpenCV-style *world-to-camera* matrices ``w2c`` ``[4, 4]``:
  camera x right, y down, z forward (points in front of the camera have positive depth ``z``).
* **nerfstudio boundary**: nerfstudio (and ``transforms.json``) stores *camera-to-world* ``c2w`` with OpenGL axes
  (x right, y up, z back). Convert only with :func:`opencv_w2c_to_opengl_c2w` / :func:`opengl_c2w_to_opencv_w2c`.
* **Intrinsics** ``K`` ``[3, 3]`` are in pixels. **Pixel coordinates** put the centre of the top-left pixel at
  ``(0.5, 0.5)`` (as nerfstudio, gsplat and COLMAP do), so the image centre is ``(W / 2, H / 2)`` and pixel
  ``[row i, col j]`` covers ``[j, j + 1) x [i, i + 1)``. OpenCV puts that centre at ``(0, 0)``: points coming out of
  OpenCV get :data:`OPENCV_TO_PIXEL_CENTRE` added (:func:`from_opencv_pixels`) and points going in get it removed.
* **Quaternions** are ``(w, x, y, z)``, scalar first (as gsplat and nerfstudio).
* **Times** are normalised to ``[0, 1]`` over the video; frame order is file-name order (:func:`normalised_times`).

Functions accept numpy arrays or torch tensors (the same type comes back) unless the name says otherwise.
"""

from __future__ import annotations

from typing import Any

import numpy as np

OPENCV_TO_PIXEL_CENTRE = 0.5
"""Add to OpenCV pixel coordinates (top-left pixel centre at 0) to get ours (top-left pixel centre at 0.5)."""

OPENCV_TO_OPENGL_AXES = np.diag([1.0, -1.0, -1.0, 1.0])
"""Right-multiply an OpenCV c2w by this to get an OpenGL c2w (flips camera y and z); it is its own inverse."""


def _is_torch(x: Any) -> bool:
    return type(x).__module__.startswith("torch")


def _xp(x: Any):
    if _is_torch(x):
        import torch

        return torch
    return np


def _constant_like(value: np.ndarray, like: Any) -> Any:
    """A numpy constant as the type of ``like``: a tensor on ``like``'s device with its dtype, or the array itself."""
    if _is_torch(like):
        import torch

        return torch.as_tensor(value, dtype=like.dtype, device=like.device)
    return value


def _swap_last(x: Any) -> Any:
    return x.transpose(-1, -2) if _is_torch(x) else np.swapaxes(x, -1, -2)


def from_opencv_pixels(xy: Any) -> Any:
    """OpenCV pixel coordinates ``[..., 2]`` -> project pixel coordinates (top-left pixel centre at 0.5)."""
    return xy + OPENCV_TO_PIXEL_CENTRE


def to_opencv_pixels(xy: Any) -> Any:
    """Project pixel coordinates ``[..., 2]`` -> OpenCV pixel coordinates (top-left pixel centre at 0)."""
    return xy - OPENCV_TO_PIXEL_CENTRE


def pixel_centres(height: int, width: int) -> np.ndarray:
    """Coordinates ``[H, W, 2]`` (u = x, v = y) of every pixel centre: ``(j + 0.5, i + 0.5)``."""
    v, u = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    return np.stack([u, v], axis=-1)


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Pinhole ``K`` ``[3, 3]`` in pixels (cx, cy in project pixel coordinates; image centre is (W/2, H/2))."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def quat_to_rotmat(quat: Any) -> Any:
    """Unit-normalise and convert quaternions ``[..., 4]`` (w, x, y, z) to rotation matrices ``[..., 3, 3]``."""
    xp = _xp(quat)
    norm = xp.linalg.norm(quat, axis=-1, keepdims=True) if xp is np else quat.norm(dim=-1, keepdim=True)
    q = quat / norm
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return xp.stack(rows, -1).reshape(*quat.shape[:-1], 3, 3)


def rotmat_to_quat(rotmat: np.ndarray) -> np.ndarray:
    """Rotation matrices ``[..., 3, 3]`` -> unit quaternions ``[..., 4]`` (w, x, y, z) with ``w >= 0`` (numpy)."""
    from scipy.spatial.transform import Rotation

    flat = np.asarray(rotmat, dtype=np.float64).reshape(-1, 3, 3)
    xyzw = Rotation.from_matrix(flat).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    wxyz *= np.where(wxyz[:, :1] < 0, -1.0, 1.0)
    return wxyz.reshape(*np.shape(rotmat)[:-2], 4)


def make_w2c(rotation: Any, translation: Any) -> Any:
    """Stack ``R`` ``[..., 3, 3]`` and ``t`` ``[..., 3]`` (x_cam = R x_world + t) into ``w2c`` ``[..., 4, 4]``."""
    xp = _xp(rotation)
    top = xp.concatenate([rotation, translation[..., :, None]], -1)
    bottom = xp.zeros_like(top[..., :1, :])
    bottom[..., 0, 3] = 1.0
    return xp.concatenate([top, bottom], -2)


def invert_rigid(matrix: Any) -> Any:
    """Invert rigid transforms ``[..., 4, 4]`` exactly (R^T, -R^T t)."""
    rot_t = _swap_last(matrix[..., :3, :3])
    return make_w2c(rot_t, -(rot_t @ matrix[..., :3, 3:4])[..., 0])


def opencv_w2c_to_opengl_c2w(w2c: Any) -> Any:
    """OpenCV world-to-camera ``[..., 4, 4]`` -> nerfstudio/OpenGL camera-to-world ``[..., 4, 4]``."""
    return invert_rigid(w2c) @ _constant_like(OPENCV_TO_OPENGL_AXES, w2c)


def opengl_c2w_to_opencv_w2c(c2w: Any) -> Any:
    """nerfstudio/OpenGL camera-to-world ``[..., 4, 4]`` -> OpenCV world-to-camera ``[..., 4, 4]``."""
    return invert_rigid(c2w @ _constant_like(OPENCV_TO_OPENGL_AXES, c2w))


def camera_centres(w2c: Any) -> Any:
    """Camera centres in world coordinates ``[..., 3]`` from OpenCV ``w2c`` ``[..., 4, 4]``."""
    return invert_rigid(w2c)[..., :3, 3]


def transform_points(matrix: Any, points: Any) -> Any:
    """Apply ``[..., 4, 4]`` to points ``[..., P, 3]`` -> ``[..., P, 3]``."""
    return points @ _swap_last(matrix[..., :3, :3]) + matrix[..., None, :3, 3]


def project_points(points_world: Any, w2c: Any, K: Any) -> tuple[Any, Any]:
    """Pinhole projection of world points.

    Args:
        points_world: ``[..., P, 3]`` world points.
        w2c: ``[..., 4, 4]`` OpenCV world-to-camera.
        K: ``[..., 3, 3]`` intrinsics in pixels.

    Returns:
        uv ``[..., P, 2]`` in project pixel coordinates (top-left pixel centre at 0.5) and depth ``[..., P]``
        (camera z; points with depth <= 0 are behind the camera and their uv is meaningless).
    """
    cam = transform_points(w2c, points_world)
    depth = cam[..., 2]
    pix = cam @ _swap_last(K)
    return pix[..., :2] / pix[..., 2:3], depth


def unproject_pixels(uv: Any, depth: Any, w2c: Any, K: Any) -> Any:
    """Inverse of :func:`project_points`: pixels ``[..., P, 2]`` with camera depth ``[..., P]`` -> world ``[..., P, 3]``."""
    xp = _xp(uv)
    x = (uv[..., 0] - K[..., None, 0, 2]) / K[..., None, 0, 0]
    y = (uv[..., 1] - K[..., None, 1, 2]) / K[..., None, 1, 1]
    cam = xp.stack([x * depth, y * depth, depth], -1)
    return transform_points(invert_rigid(w2c), cam)


def normalised_times(num_frames: int) -> np.ndarray:
    """Frame times ``[N]`` evenly spread over ``[0, 1]`` in frame order (a single frame gets time 0)."""
    if num_frames <= 1:
        return np.zeros(max(num_frames, 0), dtype=np.float32)
    return np.linspace(0.0, 1.0, num_frames, dtype=np.float32)
