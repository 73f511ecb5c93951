"""Scene -> calibrated cameras: SPE (structural points) then self-calibration, with all outputs written into the
output folder and a cache keyed by the input frames/masks and the config (a repeated call returns at once)."""

from __future__ import annotations

import hashlib
import json
import platform
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from sc4dgs_ns.calib.export import (camera_set, plot_trajectory, relative_file_paths, sample_colours,
                                    write_calibration_json, write_colmap_model, write_ply)
from sc4dgs_ns.calib.initialise import tracks_to_observations
from sc4dgs_ns.calib.metrics import camera_metrics, match_frames, read_cameras
from sc4dgs_ns.calib.config import (CACHE_VERSION, CALIBRATION_FILE, COLMAP_DIR, PLY_FILE, POINTS_FILE,
                                    TRACKS_FILE, TRAJECTORY_FILE, TRANSFORMS_FILE, CalibrationConfig)
from sc4dgs_ns.calib.paper import paper_solve
from sc4dgs_ns.calib.solve import SolveResult, solve
from sc4dgs_ns.cameras_io import CameraSet, read_transforms_json, write_transforms_json
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.io_utils import save_npz_atomic

@dataclass
class CalibrationResult:
    """Where the outputs are and the headline numbers."""

    output_dir: Path
    cameras: CameraSet  # calibrated cameras (OpenCV w2c inside)
    focal_px: float
    points: np.ndarray  # [H, 3] structural 3D points (zeros where not valid)
    point_valid: np.ndarray  # [H] bool
    mean_error_px: float
    median_error_px: float
    per_frame_error_px: np.ndarray  # [N] mean reprojection error of each frame's inlier observations
    motion: str
    message: str
    mode: str
    timings_s: dict
    point_colours: Optional[np.ndarray] = None  # [H, 3] uint8 mean colour of each point over its sightings
    cached: bool = False
    metrics: Optional[dict] = None  # against the reference cameras, when given/found

    @property
    def transforms_path(self) -> Path:
        return self.output_dir / TRANSFORMS_FILE


def hash_inputs(paths: list[Path], masks: Optional[np.ndarray], config: CalibrationConfig) -> str:
    """SHA-256 of the frame file bytes, the motion masks [N, H, W] and the config (the cache key)."""
    digest = hashlib.sha256()
    for p in paths:
        digest.update(str(Path(p).name).encode())
        digest.update(Path(p).read_bytes())
    if masks is not None:
        digest.update(np.packbits(np.asarray(masks, bool)).tobytes())
    cfg = config.to_json()
    cfg.pop("use_cache", None)
    digest.update(json.dumps(cfg, sort_keys=True).encode())
    digest.update(str(CACHE_VERSION).encode())
    return digest.hexdigest()


def solve_tracks(tracks: dict, config: CalibrationConfig, progress: bool = False,
                 source: str = TRACKS_FILE):
    """Calibrate ``tracks`` (the arrays of tracks.npz); returns (SolveResult, Observations)."""
    missing = [k for k in ("points_2d", "point_ids", "num_points", "image_size") if k not in tracks]
    if missing:
        raise InputError(f"{source}: missing {', '.join(missing)}; it is not an SPE tracks.npz (re-run sc4dgs-spe)")
    width, height = (int(v) for v in np.asarray(tracks["image_size"]).ravel()[:2])
    names = [str(n) for n in tracks["frame_names"]] if "frame_names" in tracks else None
    obs = tracks_to_observations(tracks["points_2d"], tracks["point_ids"], int(tracks["num_points"]), names,
                                 config.min_points_per_frame, source=source)
    if config.mode == "paper":
        if progress:
            from rich.progress import Progress

            with Progress(transient=True) as bar:
                task = bar.add_task("paper-mode Adam", total=config.paper.iterations)
                result = paper_solve(obs, tracks["points_2d"], tracks["point_ids"], width, height, config.paper,
                                     progress=lambda step: bar.update(task, completed=step + 1))
        else:
            result = paper_solve(obs, tracks["points_2d"], tracks["point_ids"], width, height, config.paper)
    elif config.mode == "default":
        if progress:
            from rich.console import Console

            console = Console()
            with console.status(f"self-calibrating {obs.num_frames} frames (default mode)"):
                result = solve(obs, width, height, config.solver)
            tried = ", ".join(dict.fromkeys(m["model"] for m in result.models))
            console.print(f"camera model: {result.motion} (fitted: {tried}; scores in calibration.json)")
            if result.warning:
                console.print(f"[yellow]warning:[/yellow] {result.warning}")
        else:
            result = solve(obs, width, height, config.solver)
    else:
        raise InputError(f"--mode: unknown mode {config.mode!r}; use default or paper")
    return result, obs


def per_frame_errors(result: SolveResult, obs) -> np.ndarray:
    """Mean inlier reprojection error of each frame [N] (pixels)."""
    use = result.obs_inlier
    total = np.bincount(obs.frame[use], weights=result.obs_error_px[use], minlength=obs.num_frames)
    count = np.bincount(obs.frame[use], minlength=obs.num_frames)
    return total / np.maximum(count, 1)


def write_outputs(output_dir: Path, result: SolveResult, obs, width: int, height: int, image_paths: list[Path],
                  frame_names: list[str], times: np.ndarray, rgb: Optional[np.ndarray], config: CalibrationConfig,
                  reference: Optional[CameraSet], timings: dict, cache_key: str = "") -> CalibrationResult:
    """Write transforms.json, sparse/0, structural_points.ply, trajectory.png and calibration.json."""
    output_dir = Path(output_dir)
    tic = time.perf_counter()
    file_paths = relative_file_paths(image_paths, output_dir) if image_paths else [f"{n}.png" for n in frame_names]
    cameras = camera_set(result.w2c, result.focal_px, result.cx, result.cy, width, height, file_paths, times,
                         k1=result.k1)
    write_transforms_json(output_dir / TRANSFORMS_FILE, cameras)
    colours = sample_colours(obs, rgb, obs.num_points)
    image_names = [Path(p).name for p in image_paths] if image_paths else [f"{n}.png" for n in frame_names]
    write_colmap_model(output_dir / COLMAP_DIR, cameras, image_names, obs, result.obs_inlier, result.points,
                       result.point_valid, colours)
    write_ply(output_dir / PLY_FILE, result.points[result.point_valid], colours[result.point_valid])
    save_npz_atomic(output_dir / POINTS_FILE, points=result.points.astype(np.float32), valid=result.point_valid,
                    colours=colours)
    metrics = None
    ref_w2c = None
    if reference is not None:
        pred_m, ref_m = match_frames(cameras, reference)
        metrics = camera_metrics(pred_m, ref_m).to_dict()
        ref_w2c = ref_m.w2c if len(ref_m) == len(cameras) else None
    plot_trajectory(output_dir / TRAJECTORY_FILE, result.w2c, ref_w2c,
                    title=f"{config.mode} mode, focal {result.focal_px:.1f} px")
    timings = dict(timings, **{f"solve/{k}": v for k, v in result.timings_s.items()},
                   export=time.perf_counter() - tic)
    errors = result.obs_error_px[result.obs_inlier]
    per_frame = per_frame_errors(result, obs)
    summary = {
        "mode": config.mode, "motion": result.motion, "message": result.message,
        "focal_px": result.focal_px, "k1": result.k1, "cx": result.cx, "cy": result.cy,
        "width": width, "height": height, "num_frames": obs.num_frames,
        "num_points": int(result.point_valid.sum()), "num_point_ids": obs.num_points,
        "num_observations": int(len(obs.frame)), "num_inlier_observations": int(result.obs_inlier.sum()),
        "mean_reprojection_error_px": float(errors.mean()) if len(errors) else float("nan"),
        "median_reprojection_error_px": float(np.median(errors)) if len(errors) else float("nan"),
        "per_frame_reprojection_error_px": {n: float(e) for n, e in zip(frame_names, per_frame)},
        "model_selection": {"requested": config.solver.motion if config.mode == "default" else None,
                            "chosen": result.motion, "warning": result.warning, "models": result.models},
        "focal_hypotheses": result.hypotheses, "loss_history": result.loss_history,
        "timings_s": timings, "metrics_vs_reference": metrics, "config": config.to_json(),
        "versions": _versions(), "cache_key": cache_key,
    }
    write_calibration_json(output_dir / CALIBRATION_FILE, summary)
    return CalibrationResult(output_dir=output_dir, cameras=cameras, focal_px=result.focal_px, points=result.points,
                             point_valid=result.point_valid, mean_error_px=summary["mean_reprojection_error_px"],
                             median_error_px=summary["median_reprojection_error_px"], per_frame_error_px=per_frame,
                             motion=result.motion, message=result.message, mode=config.mode, timings_s=timings,
                             point_colours=colours, metrics=metrics)


def _versions() -> dict:
    import cv2
    import scipy
    import torch

    out = {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
           "opencv": cv2.__version__, "torch": torch.__version__}
    try:
        import pycolmap

        out["pycolmap"] = pycolmap.__version__
    except ImportError:
        pass
    try:
        from importlib.metadata import version

        out["sc4dgs-ns"] = version("sc4dgs-ns")
    except Exception:
        pass
    return out


def load_cached(output_dir: Path, cache_key: str) -> Optional[CalibrationResult]:
    """The stored result when ``calibration.json`` has this cache key and every output exists; else None."""
    output_dir = Path(output_dir)
    path = output_dir / CALIBRATION_FILE
    needed = [TRANSFORMS_FILE, PLY_FILE, POINTS_FILE, TRAJECTORY_FILE, f"{COLMAP_DIR}/images.bin", TRACKS_FILE]
    if not path.exists() or not all((output_dir / n).exists() for n in needed):
        return None
    try:
        summary = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    if summary.get("cache_key") != cache_key:
        return None
    cameras = read_transforms_json(output_dir / TRANSFORMS_FILE)
    with np.load(output_dir / POINTS_FILE) as stored:
        points, valid = stored["points"].astype(np.float64), stored["valid"].astype(bool)
        colours = stored["colours"]
    return CalibrationResult(
        output_dir=output_dir, cameras=cameras, focal_px=float(summary["focal_px"]), points=points,
        point_valid=valid, mean_error_px=float(summary["mean_reprojection_error_px"]),
        median_error_px=float(summary["median_reprojection_error_px"]),
        per_frame_error_px=np.array(list(summary["per_frame_reprojection_error_px"].values())),
        motion=summary["motion"], message=summary["message"], mode=summary["mode"], timings_s=summary["timings_s"],
        point_colours=colours, cached=True, metrics=summary.get("metrics_vs_reference"))


def read_reference(path: Optional[Path]) -> Optional[CameraSet]:
    if path is None:
        return None
    return read_cameras(Path(path))


def calibrate_scene(data: Path, output_dir: Optional[Path] = None, config: Optional[CalibrationConfig] = None,
                    progress: bool = True) -> CalibrationResult:
    """Run SPE + self-calibration on a scene and write every output into ``output_dir`` (default
    ``<scene>/sc4dgs/``); a second call with the same frames, masks and config returns the cached result."""
    from sc4dgs_ns.frames import default_output_dir, load_frames
    from sc4dgs_ns.spe.extract import extract_structural_points
    from sc4dgs_ns.spe.visualise import write_track_pictures

    config = config if config is not None else CalibrationConfig()
    data = Path(data)
    output_dir = Path(output_dir) if output_dir is not None else default_output_dir(data)
    timings: dict = {}
    tic = time.perf_counter()
    frames = load_frames(data, cache_dir=output_dir)
    timings["load_frames"] = time.perf_counter() - tic
    cache_key = hash_inputs(list(frames.image_paths), frames.masks, config)
    if config.use_cache:
        cached = load_cached(output_dir, cache_key)
        if cached is not None:
            return cached
    config.spe.validate()
    tic = time.perf_counter()
    points = extract_structural_points(frames, config.spe, progress=progress)
    points.save(output_dir / TRACKS_FILE)
    write_track_pictures(frames, points, output_dir)
    timings["spe"] = time.perf_counter() - tic
    tic = time.perf_counter()
    result, obs = solve_tracks(_tracks_dict(points), config, progress=progress,
                               source=str(output_dir / TRACKS_FILE))
    timings["calibrate"] = time.perf_counter() - tic
    reference = read_reference(config.reference)
    if reference is None and frames.reference_cameras is not None and frames.reference_cameras.suffix == ".json":
        reference = read_reference(frames.reference_cameras)
    return write_outputs(output_dir, result, obs, frames.width, frames.height, list(frames.image_paths),
                         list(frames.names), frames.times, frames.rgb, config, reference, timings, cache_key)


def _tracks_dict(points) -> dict:
    return {"points_2d": points.points_2d, "point_ids": points.point_ids, "num_points": points.num_points,
            "image_size": np.asarray(points.image_size), "frame_names": np.asarray(points.frame_names),
            "times": points.times}


def calibrate_tracks_file(tracks_path: Path, output_dir: Path, config: Optional[CalibrationConfig] = None,
                          image_paths: Optional[list[Path]] = None, rgb: Optional[np.ndarray] = None,
                          reference: Optional[CameraSet] = None) -> CalibrationResult:
    """Calibrate an existing ``tracks.npz`` (no SPE) and write the outputs into ``output_dir``."""
    from sc4dgs_ns.spe.extract import StructuralPoints

    config = config if config is not None else CalibrationConfig()
    tracks = _tracks_dict(StructuralPoints.load(tracks_path))  # InputError for a missing or malformed file
    tic = time.perf_counter()
    result, obs = solve_tracks(tracks, config, source=str(tracks_path))
    timings = {"calibrate": time.perf_counter() - tic}
    width, height = (int(v) for v in np.asarray(tracks["image_size"]).ravel()[:2])
    names = [str(n) for n in tracks["frame_names"]]
    times = np.asarray(tracks["times"], np.float32)
    return write_outputs(Path(output_dir), result, obs, width, height, image_paths or [], names, times, rgb, config,
                         reference, timings)
