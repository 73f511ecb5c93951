"""Scene -> calibrated cameras: SPE (structural points) then self-calibration, with all outputs written into the
output folder and a cache keyed by the input frames/masks, the config and the reference cameras (a repeated call
returns at once).

The cache is all or nothing: ``calibration.json``, written last, records the cache key and the SHA-256 of every
other file of the result (``outputs``); a result is reused only when every one of them is there with that content.
A file rewritten by another run (an interrupted or failed one, ``sc4dgs-spe`` alone) or damaged is reported in one
line and the scene is calibrated again. Runs on one output folder are serialised by a lock, and the temporary files
of a killed run are removed by the next one.
"""

from __future__ import annotations

import hashlib
import json
import platform
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Optional, Sequence

import numpy as np

from sc4dgs_ns.calib.export import (camera_set, plot_trajectory, relative_file_paths, sample_colours,
                                    write_calibration_json, write_colmap_model, write_ply)
from sc4dgs_ns.calib.initialise import tracks_to_observations
from sc4dgs_ns.calib.metrics import camera_metrics, match_frames, read_cameras
from sc4dgs_ns.calib.config import (CACHE_VERSION, CALIBRATION_FILE, COLMAP_DIR, PLY_FILE, POINTS_FILE,
                                    TRACKS_FILE, TRAJECTORY_FILE, TRANSFORMS_FILE, CalibrationConfig)
from sc4dgs_ns.calib.solve import SolveResult, solve_sparse_frames
from sc4dgs_ns.cameras_io import CameraSet, read_transforms_json, write_transforms_json
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.io_utils import (ensure_writable_dir, output_lock, remove_stale_temps, save_npz_atomic,
                                sha256_file)
from sc4dgs_ns.masks.config import MASKS_DIR, MASKS_SHEET
from sc4dgs_ns.spe.config import SPE_OUTPUTS

if TYPE_CHECKING:
    from sc4dgs_ns.frames import Frames, VideoOptions

CALIBRATION_OUTPUTS = (TRANSFORMS_FILE, PLY_FILE, POINTS_FILE, TRAJECTORY_FILE)
"""What the calibration always writes besides calibration.json."""
COLMAP_OUTPUTS = (f"{COLMAP_DIR}/cameras.bin", f"{COLMAP_DIR}/images.bin", f"{COLMAP_DIR}/points3D.bin")
"""The COLMAP model, written where pycolmap is installed (listed in the manifest, and then verified, when written)."""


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
    given_mask_paths: Optional[list[Path]] = None  # [N] the scene's own mask file of each frame, if it has masks

    @property
    def transforms_path(self) -> Path:
        return self.output_dir / TRANSFORMS_FILE


def hash_inputs(frames: Frames, config: CalibrationConfig, file_paths: Sequence[str], reference_digest: str) -> str:
    """The cache key: SHA-256 of the decoded frames (names, pixels [N, H, W, 3]), the motion masks [N, H, W], the
    frame paths written into transforms.json, the config and the reference cameras' content."""
    digest = hashlib.sha256()
    for name in frames.names:
        digest.update(f"{name}\n".encode())
    digest.update(np.ascontiguousarray(frames.rgb).tobytes())
    if frames.masks is not None:
        digest.update(np.packbits(np.asarray(frames.masks, bool)).tobytes())
    digest.update(json.dumps(list(file_paths)).encode())
    cfg = config.to_json()
    cfg.pop("use_cache", None)
    cfg.get("masks_estimator", {}).pop("flow_memory_gb", None)  # how much memory, not what comes out
    digest.update(json.dumps(cfg, sort_keys=True).encode())
    digest.update(reference_digest.encode())
    digest.update(str(CACHE_VERSION).encode())
    return digest.hexdigest()


def output_digests(output_dir: Path, names: Sequence[str]) -> dict[str, str]:
    """SHA-256 of each output file ``names`` (paths relative to ``output_dir``)."""
    return {name: sha256_file(Path(output_dir) / name) for name in names}


def solve_tracks(tracks: dict, config: CalibrationConfig, progress: bool = False,
                 source: str = TRACKS_FILE):
    """Calibrate ``tracks`` (the arrays of tracks.npz); returns (SolveResult, Observations)."""
    missing = [k for k in ("points_2d", "point_ids", "num_points", "image_size") if k not in tracks]
    if missing:
        raise InputError(f"{source}: missing {', '.join(missing)}; it is not an SPE tracks.npz (re-run sc4dgs-spe)")
    width, height = (int(v) for v in np.asarray(tracks["image_size"]).ravel()[:2])
    names = [str(n) for n in tracks["frame_names"]] if "frame_names" in tracks else None
    poor_frames_ok = config.mode == "default"  # the default solver registers them after the others
    obs = tracks_to_observations(tracks["points_2d"], tracks["point_ids"], int(tracks["num_points"]), names,
                                 0 if poor_frames_ok else config.min_points_per_frame, source=source)
    if config.mode == "paper":
        from sc4dgs_ns.calib.paper import paper_solve  # torch: imported only when paper mode runs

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
                result = solve_sparse_frames(obs, width, height, config.solver, config.min_points_per_frame, names,
                                             source)
            tried = ", ".join(dict.fromkeys(m["model"] for m in result.models))
            console.print(f"camera model: {result.motion} (fitted: {tried}; scores in calibration.json)")
            if result.warning:
                console.print(f"[yellow]warning:[/yellow] {result.warning}")
        else:
            result = solve_sparse_frames(obs, width, height, config.solver, config.min_points_per_frame, names,
                                         source)
    else:
        raise InputError(f"--mode: unknown mode {config.mode!r}; use default or paper")
    return result, obs


def per_frame_errors(result: SolveResult, obs) -> np.ndarray:
    """Mean inlier reprojection error of each frame [N] (pixels); NaN for a frame with no inlier observation (its
    pose is not supported by any track)."""
    use = result.obs_inlier
    total = np.bincount(obs.frame[use], weights=result.obs_error_px[use], minlength=obs.num_frames)
    count = np.bincount(obs.frame[use], minlength=obs.num_frames)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def write_outputs(output_dir: Path, result: SolveResult, obs, width: int, height: int, image_paths: list[Path],
                  frame_names: list[str], times: np.ndarray, rgb: Optional[np.ndarray], config: CalibrationConfig,
                  reference: Optional[CameraSet], timings: dict, cache_key: str = "",
                  recorded_inputs: Sequence[str] = (), masks: Optional[dict] = None) -> CalibrationResult:
    """Write transforms.json, sparse/0, structural_points.ply, trajectory.png and, last, calibration.json, which
    records the SHA-256 of each of them and of ``recorded_inputs`` (files of this run already in ``output_dir``:
    the SPE outputs, converted frames, masks), the manifest :func:`load_cached` checks. ``masks`` is recorded as
    calibration.json's ``masks`` ({"source": "given" | "estimated" | "none", "dir": "masks" or None, stats})."""
    output_dir = Path(output_dir)
    tic = time.perf_counter()
    file_paths = relative_file_paths(image_paths, output_dir) if image_paths else [f"{n}.png" for n in frame_names]
    cameras = camera_set(result.w2c, result.focal_px, result.cx, result.cy, width, height, file_paths, times,
                         k1=result.k1)
    write_transforms_json(output_dir / TRANSFORMS_FILE, cameras)
    colours = sample_colours(obs, rgb, obs.num_points)
    image_names = [Path(p).name for p in image_paths] if image_paths else [f"{n}.png" for n in frame_names]
    colmap_written = write_colmap_model(output_dir / COLMAP_DIR, cameras, image_names, obs, result.obs_inlier,
                                        result.points, result.point_valid, colours) is not None
    write_ply(output_dir / PLY_FILE, result.points[result.point_valid], colours[result.point_valid])
    save_npz_atomic(output_dir / POINTS_FILE, points=result.points.astype(np.float32), valid=result.point_valid,
                    colours=colours)
    metrics = None
    ref_w2c = None
    if reference is not None:
        try:
            pred_m, ref_m = match_frames(cameras, reference)
            metrics = camera_metrics(pred_m, ref_m).to_dict()
            ref_w2c = ref_m.w2c if len(ref_m) == len(cameras) else None
        except (InputError, ValueError, np.linalg.LinAlgError) as exc:
            warn(f"reference cameras not comparable ({exc}); no metrics")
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
        "per_frame_reprojection_error_px": {n: float(e) if np.isfinite(e) else None  # None: no inlier there
                                            for n, e in zip(frame_names, per_frame)},
        "model_selection": {"requested": config.solver.motion if config.mode == "default" else None,
                            "chosen": result.motion, "warning": result.warning, "models": result.models},
        "masks": masks if masks is not None else {"source": "none", "dir": None},
        "focal_hypotheses": result.hypotheses, "loss_history": result.loss_history,
        "timings_s": timings, "metrics_vs_reference": metrics, "config": config.to_json(),
        "versions": _versions(), "cache_key": cache_key,
        "outputs": output_digests(output_dir, [*recorded_inputs, *CALIBRATION_OUTPUTS,
                                               *(COLMAP_OUTPUTS if colmap_written else ())]),
    }
    write_calibration_json(output_dir / CALIBRATION_FILE, summary)
    return CalibrationResult(output_dir=output_dir, cameras=cameras, focal_px=result.focal_px, points=result.points,
                             point_valid=result.point_valid, mean_error_px=summary["mean_reprojection_error_px"],
                             median_error_px=summary["median_reprojection_error_px"], per_frame_error_px=per_frame,
                             motion=result.motion, message=result.message, mode=config.mode, timings_s=timings,
                             point_colours=colours, metrics=metrics)


def _versions() -> dict:
    """Versions of the libraries behind a result (read from the installed metadata: nothing heavy is imported)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for package in ("numpy", "scipy", "opencv-contrib-python-headless", "torch", "pycolmap", "sc4dgs-ns"):
        try:
            out[package] = version(package)
        except PackageNotFoundError:
            pass
    return out


def warn(message: str) -> None:
    """One ``warning: ...`` line on stderr (also under ns-train, whose logging we do not own)."""
    print(f"warning: {message}", file=sys.stderr, flush=True)


def load_cached(output_dir: Path, cache_key: str) -> tuple[Optional[CalibrationResult], str]:
    """(the stored result, "") when ``calibration.json`` has this cache key and every file its manifest names is
    there with the recorded SHA-256; else (None, why not: one line, "" when there is no calibration at all)."""
    output_dir = Path(output_dir)
    path = output_dir / CALIBRATION_FILE
    if not path.exists():
        return None, ""
    try:
        summary = json.loads(path.read_text())
        outputs = summary["outputs"]
        stored_key = summary["cache_key"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError):
        return None, f"{path}: damaged or from an older version; calibrating again"
    if stored_key != cache_key:
        return None, ""
    needed = [*SPE_OUTPUTS, *CALIBRATION_OUTPUTS]
    if not isinstance(outputs, dict) or any(name not in outputs for name in needed):
        return None, f"{path}: its list of outputs is incomplete (damaged); calibrating again"
    for name, digest in outputs.items():
        file = output_dir / name
        if not file.is_file():
            return None, f"{file}: missing from the cached calibration; calibrating again"
        if sha256_file(file) != digest:
            return None, (f"{file}: differs from the file the cached calibration wrote (damaged or rewritten by "
                          "another run); calibrating again")
    try:
        cameras = read_transforms_json(output_dir / TRANSFORMS_FILE)
        with np.load(output_dir / POINTS_FILE) as stored:
            points, valid = stored["points"].astype(np.float64), stored["valid"].astype(bool)
            colours = stored["colours"]
        result = CalibrationResult(
            output_dir=output_dir, cameras=cameras, focal_px=float(summary["focal_px"]), points=points,
            point_valid=valid, mean_error_px=float(summary["mean_reprojection_error_px"]),
            median_error_px=float(summary["median_reprojection_error_px"]),
            per_frame_error_px=np.array([np.nan if e is None else e
                                         for e in summary["per_frame_reprojection_error_px"].values()], float),
            motion=summary["motion"], message=summary["message"], mode=summary["mode"],
            timings_s=summary["timings_s"], point_colours=colours, cached=True,
            metrics=summary.get("metrics_vs_reference"))
    except (InputError, OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return None, f"{path}: unreadable cached result ({exc}); calibrating again"
    return result, ""


def reference_digest(path: Optional[Path]) -> str:
    """SHA-256 of the reference cameras' content (a file, or every file of a COLMAP folder); "none" without."""
    if path is None or not Path(path).exists():
        return "none"
    path = Path(path)
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    digest = hashlib.sha256()
    for file in files:
        digest.update(f"{file.relative_to(path) if path.is_dir() else file.name}\n{sha256_file(file)}\n".encode())
    return digest.hexdigest()


def usable_reference(path: Optional[Path], frame_names: Sequence[str]) -> Optional[CameraSet]:
    """The reference cameras at ``path`` when they can be read and compared with these frames; else a warning and
    None (the reference only feeds the metrics: it never stops a calibration)."""
    if path is None:
        return None
    try:
        reference = read_cameras(Path(path))
    except InputError as exc:
        warn(f"{exc}; calibrating without evaluation against the reference")
        return None
    stems = {Path(p).stem for p in reference.file_paths}
    shared = sum(name in stems for name in frame_names)
    if shared < 2 and len(reference) != len(frame_names):
        warn(f"{path}: {len(reference)} reference cameras, none named after the {len(frame_names)} frames; "
             "calibrating without evaluation against the reference")
        return None
    return reference


def calibrate_scene(data: Path, output_dir: Optional[Path] = None, config: Optional[CalibrationConfig] = None,
                    progress: bool = True, video: Optional[VideoOptions] = None) -> CalibrationResult:
    """Run SPE + self-calibration on a scene and write every output into ``output_dir`` (default
    ``<scene>/sc4dgs/``); a second call with the same frames, masks, config and reference returns the cached
    result. ``video`` says how a video input is decoded (:class:`~sc4dgs_ns.frames.VideoOptions`). Every setting
    and the output folder are checked before any work."""
    from sc4dgs_ns.frames import default_output_dir, load_frames
    from sc4dgs_ns.masks.output import remove_masks, write_masks
    from sc4dgs_ns.spe.extract import extract_structural_points
    from sc4dgs_ns.spe.visualise import write_track_pictures

    config = config if config is not None else CalibrationConfig()
    config.validate()
    if video is not None:
        video.validate()
    data = Path(data)
    if not data.exists():
        raise InputError(f"--data {data}: not found; give a scene folder or a video")
    output_dir = Path(output_dir) if output_dir is not None else default_output_dir(data)
    ensure_writable_dir(output_dir)
    with output_lock(output_dir):
        remove_stale_temps(output_dir, [*SPE_OUTPUTS, *CALIBRATION_OUTPUTS, *COLMAP_OUTPUTS, CALIBRATION_FILE,
                                        "frames", "write-test", Path(COLMAP_DIR).parent.name, MASKS_DIR,
                                        MASKS_SHEET])
        remove_stale_temps(output_dir / Path(COLMAP_DIR).parent, [Path(COLMAP_DIR).name])
        timings: dict = {}
        tic = time.perf_counter()
        frames = load_frames(data, cache_dir=output_dir, video=video, progress=progress)
        timings["load_frames"] = time.perf_counter() - tic
        mask_source = resolve_mask_source(config.masks, frames, data)
        if mask_source != "given":
            frames = replace(frames, masks=None)
        reference_path = config.reference
        if reference_path is None and frames.reference_cameras is not None \
                and frames.reference_cameras.suffix == ".json":
            reference_path = frames.reference_cameras
        reference = usable_reference(reference_path, frames.names)
        image_paths = list(frames.image_paths)
        file_paths = relative_file_paths(image_paths, output_dir)
        cache_key = hash_inputs(frames, config, file_paths, reference_digest(reference_path))
        if config.use_cache:
            cached, why_not = load_cached(output_dir, cache_key)
            if cached is not None:
                cached.given_mask_paths = frames.mask_paths if mask_source == "given" else None
                return cached
            if why_not:
                warn(why_not)
        masks_summary = {"source": mask_source, "dir": MASKS_DIR if mask_source != "none" else None}
        if mask_source == "estimated":
            from sc4dgs_ns.masks.estimate import estimate_masks

            tic = time.perf_counter()
            estimated = estimate_masks(frames, config, progress=progress)
            frames = replace(frames, masks=estimated.masks)
            masks_summary.update(estimated.stats)
            timings["masks"] = time.perf_counter() - tic
        calibration_frames = frames  # the estimated masks snapped within a narrower band (calibration_band_fraction)
        if mask_source == "estimated" and estimated.calibration_masks is not None:
            calibration_frames = replace(frames, masks=estimated.calibration_masks)
        tic = time.perf_counter()
        points = extract_structural_points(calibration_frames, config.spe, progress=progress)
        points.save(output_dir / TRACKS_FILE)
        write_track_pictures(calibration_frames, points, output_dir)  # the masks its points were drawn around
        timings["spe"] = time.perf_counter() - tic
        tic = time.perf_counter()
        result, obs = solve_tracks(tracks_dict(points), config, progress=progress,
                                   source=str(output_dir / TRACKS_FILE))
        timings["calibrate"] = time.perf_counter() - tic
        converted = [p for p in file_paths if not p.startswith("..") and not Path(p).is_absolute()]
        written_masks = []
        if frames.masks is not None:  # written after SPE: a run stopped before them leaves a mixture, never cached
            written_masks = write_masks(output_dir, frames.rgb, frames.masks, frames.names)
            per_frame = frames.masks.reshape(len(frames), -1).mean(1)
            masks_summary.update(moving_fraction_mean=float(per_frame.mean()),
                                 frames_with_motion=int((per_frame > 0).sum()))
            if calibration_frames.masks is not frames.masks:  # the narrower snapping SPE and the solver used
                masks_summary["calibration_moving_fraction_mean"] = float(calibration_frames.masks.mean())
        else:
            remove_masks(output_dir)
        calibrated = write_outputs(output_dir, result, obs, frames.width, frames.height, image_paths,
                                   list(frames.names), frames.times, frames.rgb, config, reference, timings,
                                   cache_key, recorded_inputs=[*SPE_OUTPUTS, *converted, *written_masks],
                                   masks=masks_summary)
        calibrated.given_mask_paths = frames.mask_paths if mask_source == "given" else None
        return calibrated


def resolve_mask_source(mode: str, frames: Frames, data: Path) -> str:
    """Which masks a calibration uses ("given", "estimated" or "none") for ``--config.masks`` ``mode``: auto means
    the scene's masks when it has them and estimated ones otherwise; given without masks is an :class:`InputError`
    naming the folder."""
    from sc4dgs_ns.frames import scene_dir

    if mode == "none":
        return "none"
    if frames.masks is not None:
        return "given"
    if mode == "given":
        raise InputError(f"--config.masks given: {scene_dir(Path(data)) / 'masks'} not found; put one PNG per frame "
                         "there (same names as the frames, non-zero = moving) or use --config.masks auto")
    return "estimated"


def tracks_dict(points) -> dict:
    return {"points_2d": points.points_2d, "point_ids": points.point_ids, "num_points": points.num_points,
            "image_size": np.asarray(points.image_size), "frame_names": np.asarray(points.frame_names),
            "times": points.times}


def calibrate_tracks_file(tracks_path: Path, output_dir: Path, config: Optional[CalibrationConfig] = None,
                          image_paths: Optional[list[Path]] = None, rgb: Optional[np.ndarray] = None,
                          reference: Optional[CameraSet] = None) -> CalibrationResult:
    """Calibrate an existing ``tracks.npz`` (no SPE) and write the outputs into ``output_dir``."""
    from sc4dgs_ns.spe.extract import StructuralPoints

    config = config if config is not None else CalibrationConfig()
    tracks = tracks_dict(StructuralPoints.load(tracks_path))  # InputError for a missing or malformed file
    tic = time.perf_counter()
    result, obs = solve_tracks(tracks, config, source=str(tracks_path))
    timings = {"calibrate": time.perf_counter() - tic}
    width, height = (int(v) for v in np.asarray(tracks["image_size"]).ravel()[:2])
    names = [str(n) for n in tracks["frame_names"]]
    times = np.asarray(tracks["times"], np.float32)
    return write_outputs(Path(output_dir), result, obs, width, height, image_paths or [], names, times, rgb, config,
                         reference, timings)
