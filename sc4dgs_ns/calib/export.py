"""Write a calibration to disk: nerfstudio ``transforms.json``, COLMAP ``sparse/0`` (pycolmap),
``structural_points.ply``, ``trajectory.png`` and ``calibration.json``. Every write is atomic."""

from __future__ import annotations

import logging

import os
from pathlib import Path
from typing import Optional

import numpy as np

from sc4dgs_ns.cameras_io import CameraSet
from sc4dgs_ns.calib.optimise import Observations
from sc4dgs_ns.geometry import camera_centres
from sc4dgs_ns.io_utils import atomic_dir, atomic_path, write_json_atomic


def relative_file_paths(image_paths: list[Path], output_dir: Path) -> list[str]:
    """Image paths as seen from ``output_dir`` (relative when possible, else absolute)."""
    out = []
    for p in image_paths:
        try:
            out.append(os.path.relpath(Path(p).resolve(), Path(output_dir).resolve()))
        except ValueError:
            out.append(str(Path(p).resolve()))
    return out


def camera_set(w2c: np.ndarray, focal_px: float, cx: float, cy: float, width: int, height: int,
               file_paths: list[str], times: np.ndarray, k1: float = 0.0) -> CameraSet:
    """One shared pinhole (plus optional k1) camera for all frames."""
    n = len(w2c)
    extra = {"k1": float(k1), "k2": 0.0, "p1": 0.0, "p2": 0.0} if k1 != 0.0 else {}
    return CameraSet(w2c=np.asarray(w2c, float), fx=np.full(n, focal_px), fy=np.full(n, focal_px),
                     cx=np.full(n, cx), cy=np.full(n, cy), width=int(width), height=int(height),
                     file_paths=list(file_paths), times=np.asarray(times, np.float32), extra=extra)


def write_colmap_model(folder: Path, cameras: CameraSet, image_names: list[str], obs: Observations,
                       obs_inlier: np.ndarray, points: np.ndarray, point_valid: np.ndarray,
                       colours: Optional[np.ndarray] = None) -> Optional[Path]:
    """COLMAP model (cameras.bin, images.bin, points3D.bin) written atomically into ``folder``; None (with a
    warning) where pycolmap is not installed (a bare GPU machine), since nothing else depends on it.

    One SIMPLE_RADIAL camera (PINHOLE when k1 is 0), one image per frame holding its 2D observations (COLMAP's pixel
    convention, centre of the top-left pixel at 0.5, is ours), one 3D point per valid structural point with its
    inlier observations as the track.
    """
    try:
        import pycolmap
    except ImportError:
        logging.getLogger(__name__).warning("pycolmap is not installed: %s not written", folder)
        return None

    k1 = float(cameras.extra.get("k1", 0.0))
    f, cx, cy = float(cameras.fx[0]), float(cameras.cx[0]), float(cameras.cy[0])
    if k1 != 0.0:
        cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=cameras.width, height=cameras.height,
                              params=[f, cx, cy, k1], camera_id=1)
    else:
        cam = pycolmap.Camera(model="PINHOLE", width=cameras.width, height=cameras.height, params=[f, f, cx, cy],
                              camera_id=1)
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(cam)
    order = np.lexsort((obs.point, obs.frame))
    keypoint_index = np.empty(len(order), np.int64)
    counts = np.bincount(obs.frame, minlength=len(cameras))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    keypoint_index[order] = np.arange(len(order)) - np.repeat(starts, counts)
    for i in range(len(cameras)):
        rows = order[starts[i]: starts[i] + counts[i]]
        image = pycolmap.Image(name=image_names[i], keypoints=obs.uv[rows].astype(np.float64).reshape(-1, 2),
                               camera_id=1, image_id=i + 1)
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(cameras.w2c[i, :3, :3]), cameras.w2c[i, :3, 3].copy())
        rec.add_image_with_trivial_frame(image, pose)
    use = obs_inlier & point_valid[obs.point]
    by_point = np.argsort(obs.point[use], kind="stable")
    frames, kps, pts = obs.frame[use][by_point], keypoint_index[use][by_point], obs.point[use][by_point]
    bounds = np.searchsorted(pts, np.arange(len(points) + 1))
    for p in np.flatnonzero(point_valid):
        a, b = bounds[p], bounds[p + 1]
        if b - a < 2:
            continue
        track = pycolmap.Track()
        for fr, kp in zip(frames[a:b], kps[a:b]):
            track.add_element(int(fr) + 1, int(kp))
        colour = colours[p] if colours is not None else np.array([128, 128, 128])
        rec.add_point3D(points[p].astype(np.float64), track, np.asarray(colour, np.uint8))
    with atomic_dir(folder) as tmp:
        rec.write(str(tmp))
    return Path(folder)


def write_ply(path: Path, points: np.ndarray, colours: np.ndarray) -> Path:
    """ASCII PLY of points [P, 3] with uint8 colours [P, 3]."""
    header = ("ply\nformat ascii 1.0\n"
              f"element vertex {len(points)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n")
    body = "".join(f"{x:.6f} {y:.6f} {z:.6f} {r} {g} {b}\n" for (x, y, z), (r, g, b) in zip(points, colours))
    with atomic_path(path) as tmp:
        tmp.write_text(header + body)
    return Path(path)


def sample_colours(obs: Observations, rgb: Optional[np.ndarray], num_points: int) -> np.ndarray:
    """Mean colour [H, 3] uint8 of each point over its observations in the frames ``rgb`` [N, h, w, 3] (grey
    without frames)."""
    if rgb is None:
        return np.full((num_points, 3), 128, np.uint8)
    h, w = rgb.shape[1:3]
    col = np.clip(np.floor(obs.uv[:, 0]).astype(int), 0, w - 1)
    row = np.clip(np.floor(obs.uv[:, 1]).astype(int), 0, h - 1)
    values = rgb[obs.frame, row, col].astype(np.float64)
    total = np.zeros((num_points, 3))
    np.add.at(total, obs.point, values)
    count = np.maximum(np.bincount(obs.point, minlength=num_points), 1)
    return np.clip(total / count[:, None], 0, 255).astype(np.uint8)


def plot_trajectory(path: Path, w2c: np.ndarray, reference_w2c: Optional[np.ndarray] = None,
                    title: str = "camera centres") -> Path:
    """Top view (x-z) and side view (x-y) of the camera centres, in the reference's world (the prediction Sim3-aligned
    to it) when given, else in ours (the first camera's OpenCV axes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sc4dgs_ns.calib.metrics import align_cameras
    from sc4dgs_ns.geometry import invert_rigid

    centres = camera_centres(np.asarray(w2c, float))
    ref = None
    if reference_w2c is not None and len(reference_w2c) == len(w2c):
        # show the prediction in the reference frame
        aligned, _, _ = align_cameras(invert_rigid(np.asarray(w2c, float)), invert_rigid(np.asarray(reference_w2c)))
        centres = aligned[:, :3, 3]
        ref = camera_centres(np.asarray(reference_w2c, float))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5))
    for ax, (a, b, name) in zip(axes, [(0, 2, "top view (x, z)"), (0, 1, "side view (x, y)")]):
        if ref is not None:
            ax.plot(ref[:, a], ref[:, b], "-", color="0.7", lw=4, label="reference")
        ax.plot(centres[:, a], centres[:, b], "-", color="tab:blue", lw=1.5, label="estimated")
        ax.scatter(centres[:1, a], centres[:1, b], color="tab:green", s=20, label="first frame", zorder=3)
        ax.set_title(name)
        ax.set_aspect("equal", adjustable="datalim")
        if b == 1 and ref is None:
            ax.invert_yaxis()  # our world is the first camera's (OpenCV, y down); a reference keeps its own axes
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
    return Path(path)


def write_calibration_json(path: Path, summary: dict) -> Path:
    return write_json_atomic(path, summary)
