"""Read and write camera sets: nerfstudio ``transforms.json`` (c2w, OpenGL axes, per-frame ``time``); read COLMAP
models (cameras and 3D points).

A :class:`CameraSet` holds cameras in the project convention (OpenCV ``w2c``, ``K`` in pixels; see
:mod:`sc4dgs_ns.geometry`); the OpenGL conversion happens only here, at the file boundary.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.geometry import make_w2c, normalised_times, opencv_w2c_to_opengl_c2w, opengl_c2w_to_opencv_w2c
from sc4dgs_ns.io_utils import write_json_atomic

ROTATION_TOLERANCE = 1e-3
"""Largest entry of ``R^T R - I`` accepted for a camera rotation read from a file."""


@dataclass
class CameraSet:
    """Per-frame pinhole cameras of one video."""

    w2c: np.ndarray  # [N, 4, 4] OpenCV world-to-camera
    fx: np.ndarray  # [N] focal length in pixels (x)
    fy: np.ndarray  # [N] focal length in pixels (y)
    cx: np.ndarray  # [N] principal point x (pixel-centre convention: image centre is W/2)
    cy: np.ndarray  # [N] principal point y
    width: int
    height: int
    file_paths: list[str]  # [N] image paths as written in the file (relative to its folder)
    times: np.ndarray  # [N] in [0, 1]
    extra: dict = field(default_factory=dict)  # other top-level keys (e.g. k1 distortion), kept on write

    def __len__(self) -> int:
        return len(self.w2c)

    def K(self) -> np.ndarray:
        """Intrinsics ``[N, 3, 3]``."""
        K = np.zeros((len(self), 3, 3))
        K[:, 0, 0], K[:, 1, 1], K[:, 0, 2], K[:, 1, 2], K[:, 2, 2] = self.fx, self.fy, self.cx, self.cy, 1.0
        return K


def write_transforms_json(path: str | Path, cameras: CameraSet) -> Path:
    """Write ``cameras`` as a nerfstudio ``transforms.json`` (atomically). Shared intrinsics go to the top level."""
    c2w = opencv_w2c_to_opengl_c2w(np.asarray(cameras.w2c, dtype=np.float64))
    shared = all(np.allclose(v, v[0]) for v in (cameras.fx, cameras.fy, cameras.cx, cameras.cy))
    data: dict = {"camera_model": "OPENCV", "w": int(cameras.width), "h": int(cameras.height)}
    if shared:
        data.update(fl_x=float(cameras.fx[0]), fl_y=float(cameras.fy[0]), cx=float(cameras.cx[0]),
                    cy=float(cameras.cy[0]))
    data.update(cameras.extra)
    frames = []
    for i in range(len(cameras)):
        frame = {"file_path": cameras.file_paths[i], "transform_matrix": c2w[i].tolist(),
                 "time": float(cameras.times[i])}
        if not shared:
            frame.update(fl_x=float(cameras.fx[i]), fl_y=float(cameras.fy[i]), cx=float(cameras.cx[i]),
                         cy=float(cameras.cy[i]))
        frames.append(frame)
    data["frames"] = frames
    return write_json_atomic(path, data)


def read_transforms_json(path: str | Path) -> CameraSet:
    """Read a nerfstudio ``transforms.json`` (with ``time`` per frame, else times spread over [0, 1])."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
        frames = data["frames"]
    except FileNotFoundError:
        raise InputError(f"{path}: file not found; give a nerfstudio transforms.json") from None
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: not a nerfstudio transforms.json ({exc}); it needs a 'frames' list") from None
    if not isinstance(frames, list) or not frames or not all(isinstance(f, dict) for f in frames):
        raise InputError(f"{path}: 'frames' must be a non-empty list of frame objects")
    n = len(frames)

    def per_frame(key: str) -> np.ndarray:
        try:
            values = np.array([float(f.get(key, data.get(key))) for f in frames])
        except TypeError:
            raise InputError(f"{path}: intrinsic '{key}' missing (top level or per frame)") from None
        except ValueError:
            raise InputError(f"{path}: intrinsic '{key}' is not a number") from None
        if not np.isfinite(values).all() or (key.startswith("fl_") and (values <= 0).any()):
            raise InputError(f"{path}: intrinsic '{key}' must be a finite{' positive' if key.startswith('fl_') else ''}"
                             f" number (got {values[~np.isfinite(values) | (values <= 0)][0]:g})")
        return values

    try:
        c2w = np.array([f["transform_matrix"] for f in frames], dtype=np.float64)
    except KeyError:
        raise InputError(f"{path}: a frame has no 'transform_matrix'") from None
    except (ValueError, TypeError):
        raise InputError(f"{path}: every transform_matrix must be a 4x4 (or 3x4) list of numbers") from None
    if c2w.shape == (n, 3, 4):
        c2w = np.concatenate([c2w, np.tile([[[0, 0, 0, 1.0]]], (n, 1, 1))], axis=1)
    if c2w.shape != (n, 4, 4):
        raise InputError(f"{path}: transform_matrix must be 4x4 (got shape {c2w.shape[1:]})")
    if not np.isfinite(c2w).all():
        bad = int(np.flatnonzero(~np.isfinite(c2w).all(axis=(1, 2)))[0])
        raise InputError(f"{path}: frame {bad}: transform_matrix holds NaN or infinite values")
    rotation = c2w[:, :3, :3]
    off = np.abs(np.swapaxes(rotation, 1, 2) @ rotation - np.eye(3)).max(axis=(1, 2))  # [N]
    if (off > ROTATION_TOLERANCE).any() or (np.linalg.det(rotation) <= 0).any():
        bad = int(np.flatnonzero((off > ROTATION_TOLERANCE) | (np.linalg.det(rotation) <= 0))[0])
        raise InputError(f"{path}: frame {bad}: the transform_matrix rotation is not a rotation (orthonormal, "
                         "determinant 1); give camera-to-world poses")
    if all("time" in f for f in frames):
        try:
            times = np.array([float(f["time"]) for f in frames])
        except (TypeError, ValueError):
            raise InputError(f"{path}: every 'time' must be a number in [0, 1]") from None
    else:
        times = normalised_times(n)
    known = {"frames", "camera_model", "w", "h", "fl_x", "fl_y", "cx", "cy"}
    try:
        width = int(data.get("w", frames[0].get("w", 0)))
        height = int(data.get("h", frames[0].get("h", 0)))
    except (TypeError, ValueError):
        raise InputError(f"{path}: 'w' and 'h' must be integers (pixels)") from None
    return CameraSet(
        w2c=opengl_c2w_to_opencv_w2c(c2w), fx=per_frame("fl_x"), fy=per_frame("fl_y"),
        cx=per_frame("cx") if ("cx" in data or "cx" in frames[0]) else np.full(n, width / 2),
        cy=per_frame("cy") if ("cy" in data or "cy" in frames[0]) else np.full(n, height / 2),
        width=width, height=height, file_paths=[str(f.get("file_path", "")) for f in frames],
        times=times.astype(np.float32), extra={k: v for k, v in data.items() if k not in known},
    )


def read_colmap_model(path: str | Path) -> tuple[CameraSet, np.ndarray, np.ndarray]:
    """Cameras and 3D points of a COLMAP model folder (``sparse/0``).

    Returns:
        the registered images as a :class:`CameraSet` ordered by image name (``file_paths`` = image names, times
        spread over [0, 1] in that order), the points ``[P, 3]`` and their colours ``[P, 3]`` uint8.
    """
    import pycolmap

    path = Path(path)
    if not (path / "images.bin").exists() and not (path / "images.txt").exists():
        raise InputError(f"{path}: not a COLMAP model (no images.bin/images.txt); give sparse/0 or transforms.json")
    try:
        rec = pycolmap.Reconstruction(str(path))
    except Exception as exc:  # pycolmap raises plain RuntimeErrors for unreadable models
        raise InputError(f"{path}: not a readable COLMAP model ({exc}); give sparse/0 or transforms.json") from None
    images = [im for im in sorted(rec.images.values(), key=lambda im: im.name) if im.has_pose]
    if not images:
        raise InputError(f"{path}: the COLMAP model has no registered images")
    poses = [im.cam_from_world() for im in images]
    cams = [rec.cameras[im.camera_id] for im in images]
    cameras = CameraSet(
        w2c=np.stack([make_w2c(pose.rotation.matrix(), np.asarray(pose.translation)) for pose in poses]),
        fx=np.array([c.focal_length_x for c in cams]), fy=np.array([c.focal_length_y for c in cams]),
        cx=np.array([c.principal_point_x for c in cams]), cy=np.array([c.principal_point_y for c in cams]),
        width=int(cams[0].width), height=int(cams[0].height), file_paths=[im.name for im in images],
        times=normalised_times(len(images)))
    points = list(rec.points3D.values())
    xyz = np.array([p.xyz for p in points], dtype=np.float32).reshape(-1, 3)
    rgb = np.array([p.color for p in points], dtype=np.uint8).reshape(-1, 3)
    return cameras, xyz, rgb
