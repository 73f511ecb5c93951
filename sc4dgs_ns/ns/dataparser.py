"""The ``sc4dgs-data`` nerfstudio DataParser: self-calibrated (or reference) cameras with per-frame times.

For ``--data <scene>`` it runs the self-calibration (:func:`sc4dgs_ns.calib.pipeline.calibrate_scene`, cached by
input content + config) and reads its ``transforms.json`` and ``structural_points.ply``; with
``--use-reference-cameras`` it reads the scene's ``gt_transforms.json`` (or ``--reference-cameras``: a nerfstudio
transforms.json or a COLMAP model) instead. Poses are oriented, centred and scaled as nerfstudio's own parsers do
(the applied transform is kept in ``dataparser_transform`` / ``dataparser_scale``). Frames alternate between the
splits: even frames train, odd frames evaluate (the paper's protocol). Each frame's motion mask file, when the
scene has masks, goes in ``metadata["motion_mask_filenames"]`` (see :mod:`sc4dgs_ns.ns.datamanager`): the scene's
own masks, else the ones the calibration wrote in ``<output>/masks/``.

This module is what nerfstudio's dataparser discovery imports (entry point ``nerfstudio.dataparser_configs``), in
every ``ns-*`` process: it imports no solver and changes nothing global; the process-wide hooks
(:func:`sc4dgs_ns.compat.install_hooks`) are installed when an :class:`Sc4dgsDataParser` is constructed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Optional, Tuple, Type

import numpy as np
import torch

from nerfstudio.cameras.cameras import Cameras, CameraType
from nerfstudio.data.dataparsers.base_dataparser import DataParser, DataParserConfig, DataparserOutputs
from nerfstudio.data.scene_box import SceneBox
from nerfstudio.plugins.registry_dataparser import DataParserSpecification
from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.compat import install_hooks
from sc4dgs_ns.errors import InputError

if TYPE_CHECKING:
    from sc4dgs_ns.frames import Frames, VideoOptions

MOTION_MASK_FILES = "motion_mask_filenames"
"""DataparserOutputs metadata key: the motion mask file of each image, in the images' order."""


@dataclass
class Sc4dgsDataParserConfig(DataParserConfig):
    """A monocular video of a dynamic scene; cameras come from SC-4DGS self-calibration (no poses needed)."""

    _target: Type = field(default_factory=lambda: Sc4dgsDataParser)
    data: Path = Path()
    """Scene: a folder with images/ (+ optional masks/), a video, or a DAVIS / nerfies layout."""
    output_dir: Optional[Path] = None
    """Where the calibration is written and cached (default: <scene>/sc4dgs/)."""
    max_frames: int = 0
    """Video input: keep at most this many frames, evenly spread over the clip (0: every frame)."""
    target_fps: float = 0.0
    """Video input: decode at this frame rate (0: the video's own)."""
    max_long_side_px: int = 960
    """Video input: resize frames whose long side is larger (0: keep the video's size). Image folders are read as
    given."""
    calibration: CalibrationConfig = field(default_factory=CalibrationConfig)
    """Structural points extraction + self-calibration settings."""
    use_reference_cameras: bool = False
    """Train with the reference cameras (gt_transforms.json or --reference-cameras) instead of self-calibration."""
    reference_cameras: Optional[Path] = None
    """Reference cameras: a nerfstudio transforms.json with per-frame time, or a COLMAP model folder
    (default: <scene>/gt_transforms.json)."""
    eval_mode: Literal["even-odd", "all"] = "even-odd"
    """Splits: 'even-odd' trains on even frames and evaluates on odd ones; 'all' uses every frame for both."""
    orientation_method: Literal["pca", "up", "vertical", "none"] = "up"
    """Rotate the world so that the mean camera up is +z (as nerfstudio's parsers)."""
    center_method: Literal["poses", "focus", "none"] = "poses"
    """Translate the world to the centre of the cameras."""
    auto_scale_poses: bool = True
    """Scale the world so that all cameras lie in [-1, 1]^3, and so that the 3D points' median distance to the
    cameras' centre is at most ``max_points_distance`` (a rotation-dominant video has a tiny camera extent: scaling
    by it alone would put the scene thousands of units away, out of reach of splatfacto's unit-scale thresholds)."""
    max_points_distance: float = 4.0
    """Largest median distance of the 3D points to the cameras' centre after the auto scale."""
    scale_factor: float = 1.0
    """Extra scale applied after the auto scale."""
    scene_scale: float = 1.0
    """Half size of the scene box (after scaling)."""
    min_seed_points: int = 5000
    """Top the seed points up to this many with random points along training-pixel rays (with the pixel's colour):
    a video gives a few hundred structural points at most, and reference cameras may come without any."""
    random_depth_range: Tuple[float, float] = (0.25, 2.5)
    """Depths of the random seed points when there are no 3D points to take them from, in units of the median
    camera distance to the cameras' focus of attention (with 3D points: their 5-90% depth range, widened by 20%);
    depths are log-uniform in the range, so near content gets as many points as the far background."""
    seed: int = 0
    """Seed of the random seed points."""


@dataclass
class _Scene:
    """Cameras and 3D points of the whole video, in the source world frame."""

    c2w: np.ndarray  # [N, 4, 4] OpenGL camera-to-world
    K: np.ndarray  # [N, 3, 3]
    width: int
    height: int
    times: np.ndarray  # [N] in [0, 1]
    image_paths: list[Path]  # [N]
    points_xyz: Optional[np.ndarray]  # [P, 3]
    points_rgb: Optional[np.ndarray]  # [P, 3] uint8
    mask_paths: Optional[list[Path]] = None  # [N] motion mask file of each image (None: no masks)


def read_ply_points(path: Path) -> Tuple[np.ndarray, np.ndarray]:
    """Vertices ``[P, 3]`` float and colours ``[P, 3]`` uint8 (grey where absent) of a PLY point cloud."""
    from plyfile import PlyData

    try:
        vertex = PlyData.read(str(path))["vertex"]
    except (OSError, KeyError, ValueError) as exc:
        raise InputError(f"{path}: not a readable PLY point cloud ({exc}); re-run the calibration") from None
    xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=-1).astype(np.float32)
    names = vertex.data.dtype.names
    if all(c in names for c in ("red", "green", "blue")):
        rgb = np.stack([vertex["red"], vertex["green"], vertex["blue"]], axis=-1).astype(np.uint8)
    else:
        rgb = np.full_like(xyz, 128, dtype=np.uint8)
    return xyz, rgb


def _from_transforms(path: Path, points_ply: Optional[Path]) -> _Scene:
    from sc4dgs_ns.cameras_io import read_transforms_json
    from sc4dgs_ns.geometry import opencv_w2c_to_opengl_c2w

    cameras = read_transforms_json(path)
    image_paths = [(path.parent / p).resolve() for p in cameras.file_paths]
    missing = [p for p in image_paths if not p.is_file()]
    if missing:
        raise InputError(f"{path}: image {missing[0]} of frame file_path not found; fix the file_path entries")
    points = read_ply_points(points_ply) if points_ply is not None and points_ply.is_file() else (None, None)
    return _Scene(c2w=opencv_w2c_to_opengl_c2w(cameras.w2c), K=cameras.K(), width=cameras.width,
                  height=cameras.height, times=cameras.times, image_paths=image_paths, points_xyz=points[0],
                  points_rgb=points[1])


def _ply_file_path(transforms: Path) -> Optional[Path]:
    """The point cloud a nerfstudio transforms.json names in ``ply_file_path`` (relative to it), if any."""
    try:
        name = json.loads(transforms.read_text()).get("ply_file_path")
    except (OSError, json.JSONDecodeError, AttributeError):
        return None
    return transforms.parent / name if name else None


def _from_colmap(model_dir: Path, frames: Frames) -> _Scene:
    """A COLMAP model (cameras/images/points3D); images are looked up in the scene's ``frames`` by name."""
    from sc4dgs_ns.cameras_io import read_colmap_model
    from sc4dgs_ns.geometry import opencv_w2c_to_opengl_c2w

    cameras, xyz, rgb = read_colmap_model(model_dir)
    index = {Path(name).stem: i for i, name in enumerate(cameras.file_paths)}
    missing = [n for n in frames.names if n not in index]
    if missing:
        raise InputError(f"--reference-cameras {model_dir}: frame {missing[0]} has no registered image")
    order = [index[name] for name in frames.names]
    return _Scene(c2w=opencv_w2c_to_opengl_c2w(cameras.w2c[order]), K=cameras.K()[order], width=frames.width,
                  height=frames.height, times=frames.times, image_paths=list(frames.image_paths),
                  points_xyz=xyz if len(xyz) else None, points_rgb=rgb if len(rgb) else None)


def motion_mask_files(image_paths: list[Path], given: Optional[list[Path]], given_names: list[str],
                      output_dir: Path) -> Optional[list[Path]]:
    """The motion mask file of each image ``image_paths`` (matched by file stem, the frame's name): the scene's own
    masks (``given``, one per frame ``given_names``), else ``<output_dir>/masks/<name>.png`` as the calibration
    wrote them (unless its ``calibration.json`` says that it used none); None when some image has no mask."""
    from sc4dgs_ns.calib.config import CALIBRATION_FILE
    from sc4dgs_ns.frames import MASKS_DIR_NAME

    names = [Path(p).stem for p in image_paths]
    if given is not None:
        by_name = dict(zip(given_names, given))
        if all(n in by_name for n in names):
            return [by_name[n] for n in names]
    masks_dir = output_dir / MASKS_DIR_NAME
    try:
        used = json.loads((output_dir / CALIBRATION_FILE).read_text()).get("masks")
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, AttributeError):
        used = None
    if isinstance(used, dict):
        if used.get("source") == "none":
            return None
        masks_dir = output_dir / str(used.get("dir", MASKS_DIR_NAME))
    files = [masks_dir / f"{n}.png" for n in names]
    return files if all(f.is_file() for f in files) else None


class Sc4dgsDataParser(DataParser):
    """Self-calibrated monocular video -> nerfstudio cameras with times, structural seed points and motion masks."""

    config: Sc4dgsDataParserConfig
    includes_time: bool = True

    def __init__(self, config: Sc4dgsDataParserConfig) -> None:
        install_hooks()
        super().__init__(config=config)

    def _load_scene(self) -> _Scene:
        """The cameras and points, computed (or read from the calibration cache) once per parser: nerfstudio asks
        for the train and the eval split separately."""
        if getattr(self, "_scene", None) is None:
            self._scene = self._read_scene()
        return self._scene

    def _read_scene(self) -> _Scene:
        from sc4dgs_ns.frames import default_output_dir, load_frames, scene_dir

        data = Path(self.config.data)
        if data == Path():
            raise InputError("--data is missing; give the scene: a folder with images/ or a video")
        if not data.exists():
            raise InputError(f"--data {data}: scene not found; give a folder with images/ or a video")
        if not self.config.use_reference_cameras:
            from sc4dgs_ns.calib.config import PLY_FILE
            from sc4dgs_ns.calib.pipeline import calibrate_scene

            result = calibrate_scene(data, self.config.output_dir, self.config.calibration, progress=True,
                                     video=self.video_options())
            scene = _from_transforms(result.transforms_path, Path(result.output_dir) / PLY_FILE)
            names = [Path(p).stem for p in scene.image_paths]  # transforms.json lists the frames in order
            scene.mask_paths = motion_mask_files(scene.image_paths, result.given_mask_paths, names,
                                                 Path(result.output_dir))
            return scene
        ref = self.config.reference_cameras
        if ref is None:
            from sc4dgs_ns.frames import REFERENCE_CAMERAS_FILE

            ref = scene_dir(data) / REFERENCE_CAMERAS_FILE
            if not ref.is_file():
                raise InputError(f"--data {data}: no {REFERENCE_CAMERAS_FILE} for --use-reference-cameras; "
                                 "give one with --reference-cameras PATH")
        output_dir = Path(self.config.output_dir) if self.config.output_dir is not None else default_output_dir(data)
        frames = load_frames(data, cache_dir=output_dir, video=self.video_options())  # the frames' masks
        scene = _from_colmap(ref, frames) if ref.is_dir() else _from_transforms(ref, _ply_file_path(ref))
        by_name = dict(zip(frames.names, frames.image_paths))
        names = [Path(p).stem for p in scene.image_paths]
        if all(n in by_name for n in names):  # the files training reads as we do (8-bit copies of 16-bit frames)
            scene.image_paths = [by_name[n] for n in names]
        scene.mask_paths = motion_mask_files(scene.image_paths, frames.mask_paths, frames.names, output_dir)
        return scene

    def video_options(self) -> VideoOptions:
        """How a video input is decoded: the ``max_frames``, ``target_fps``, ``max_long_side_px`` settings."""
        from sc4dgs_ns.frames import VideoOptions

        return VideoOptions(max_frames=self.config.max_frames, target_fps=self.config.target_fps,
                            max_long_side_px=self.config.max_long_side_px)

    def _depth_range(self, c2w: torch.Tensor, xyz: torch.Tensor) -> Tuple[float, float]:
        """Depth range for random seed points seen by cameras ``c2w`` ``[M, 3, 4]`` (OpenGL), given 3D points
        ``xyz`` ``[P, 3]`` (possibly empty)."""
        from nerfstudio.cameras.camera_utils import focus_of_attention

        depth = torch.einsum("mi,mpi->mp", -c2w[:, :3, 2], xyz[None] - c2w[:, None, :3, 3])  # [M, P]
        depth = depth[depth > 0]
        if len(depth) >= 10:
            low, high = torch.quantile(depth, torch.tensor([0.05, 0.9])).tolist()
            return 0.8 * low, 1.2 * high
        focus = focus_of_attention(c2w, c2w[:, :3, 3].mean(0))  # [3]
        distance = float(torch.median(torch.linalg.norm(c2w[:, :3, 3] - focus, dim=-1)))
        if distance < 1e-6:  # one camera position (a still camera) and no points: work in units of 1
            distance = 1.0
        return tuple(f * distance for f in self.config.random_depth_range)  # type: ignore[return-value]

    def _random_ray_points(self, num: int, c2w: torch.Tensor, K: torch.Tensor, image_paths: list[Path],
                           depth_range: Tuple[float, float]) -> Tuple[torch.Tensor, torch.Tensor]:
        """``num`` seed points ``[P, 3]`` and colours ``[P, 3]`` uint8 along random pixel rays of cameras ``c2w``
        ``[M, 3, 4]`` (OpenGL) with intrinsics ``K`` ``[M, 3, 3]``, at depths log-uniform in ``depth_range``."""
        from PIL import Image

        from sc4dgs_ns.geometry import opengl_c2w_to_opencv_w2c, unproject_pixels

        generator = torch.Generator().manual_seed(self.config.seed)
        cam = torch.randint(0, len(c2w), (num,), generator=generator)  # [P]
        images = torch.stack([torch.from_numpy(np.array(Image.open(p).convert("RGB"))) for p in image_paths])
        height, width = images.shape[1:3]
        u = torch.rand(num, generator=generator) * width
        v = torch.rand(num, generator=generator) * height
        near, far = (math.log(max(d, 1e-6)) for d in depth_range)
        depth = torch.exp(near + (far - near) * torch.rand(num, generator=generator))  # [P] log-uniform
        c2w_gl = torch.cat([c2w[cam, :3], torch.tensor([[[0.0, 0.0, 0.0, 1.0]]]).expand(num, 1, 4)], 1)  # [P, 4, 4]
        uv = torch.stack([u, v], -1)[:, None]  # [P, 1, 2]
        xyz = unproject_pixels(uv, depth[:, None], opengl_c2w_to_opencv_w2c(c2w_gl), K[cam])[:, 0]  # [P, 3]
        rgb = images[cam, v.long().clamp(max=height - 1), u.long().clamp(max=width - 1)]  # [P, 3]
        return xyz, rgb

    def _generate_dataparser_outputs(self, split: str = "train", **kwargs) -> DataparserOutputs:
        from nerfstudio.cameras import camera_utils

        scene = self._load_scene()
        n = len(scene.c2w)
        poses = torch.from_numpy(scene.c2w).float()  # [N, 4, 4]
        poses, transform = camera_utils.auto_orient_and_center_poses(
            poses, method=self.config.orientation_method, center_method=self.config.center_method)
        scale = 1.0
        if self.config.auto_scale_poses:
            extent = float(torch.max(torch.abs(poses[:, :3, 3])))
            if scene.points_xyz is not None and len(scene.points_xyz) > 0:
                points = torch.from_numpy(scene.points_xyz).float() @ transform[:3, :3].T + transform[:3, 3]
                distance = float(torch.median(torch.linalg.norm(points - poses[:, :3, 3].mean(0), dim=-1)))
                extent = max(extent, distance / self.config.max_points_distance)
            if extent > 1e-6:  # a still camera with no 3D points has no scale to normalise
                scale /= extent
        scale *= self.config.scale_factor
        poses[:, :3, 3] *= scale

        frame_ids = np.arange(n)
        if self.config.eval_mode == "even-odd":
            frame_ids = frame_ids[frame_ids % 2 == 0] if split == "train" else frame_ids[frame_ids % 2 == 1]
        if len(frame_ids) == 0:
            raise InputError(f"--data {self.config.data}: no frames in the {split} split; give at least 2 frames")
        idx = torch.from_numpy(frame_ids)
        K = torch.from_numpy(scene.K).float()[idx]  # [M, 3, 3]
        cameras = Cameras(
            camera_to_worlds=poses[idx], fx=K[:, 0, 0:1], fy=K[:, 1, 1:2], cx=K[:, 0, 2:3], cy=K[:, 1, 2:3],
            width=scene.width, height=scene.height, camera_type=CameraType.PERSPECTIVE,
            times=torch.from_numpy(np.asarray(scene.times, dtype=np.float32))[idx, None],
        )

        xyz, rgb = torch.zeros(0, 3), torch.zeros(0, 3, dtype=torch.uint8)
        if scene.points_xyz is not None and len(scene.points_xyz) > 0:
            xyz = torch.from_numpy(scene.points_xyz).float()  # [P, 3]
            xyz = (xyz @ transform[:3, :3].T + transform[:3, 3]) * scale
            rgb = torch.from_numpy(scene.points_rgb)
        if len(xyz) < self.config.min_seed_points:
            train_ids = np.arange(0, n, 2) if self.config.eval_mode == "even-odd" else np.arange(n)
            c2w_train, K_train = poses[train_ids], torch.from_numpy(scene.K).float()[train_ids]
            extra_xyz, extra_rgb = self._random_ray_points(
                self.config.min_seed_points - len(xyz), c2w_train, K_train,
                [scene.image_paths[i] for i in train_ids], self._depth_range(c2w_train, xyz))
            xyz, rgb = torch.cat([xyz, extra_xyz]), torch.cat([rgb, extra_rgb])

        metadata = {"points3D_xyz": xyz, "points3D_rgb": rgb}  # splatfacto's seed points
        if scene.mask_paths is not None:
            metadata[MOTION_MASK_FILES] = [scene.mask_paths[i] for i in frame_ids]
        aabb = self.config.scene_scale
        return DataparserOutputs(
            image_filenames=[scene.image_paths[i] for i in frame_ids],
            cameras=cameras,
            scene_box=SceneBox(aabb=torch.tensor([[-aabb] * 3, [aabb] * 3], dtype=torch.float32)),
            dataparser_transform=transform,
            dataparser_scale=scale,
            metadata=metadata,
        )


sc4dgs_dataparser = DataParserSpecification(
    config=Sc4dgsDataParserConfig(),
    description="Monocular video of a dynamic scene, self-calibrated by SC-4DGS (no poses or intrinsics needed).",
)
"""The ``sc4dgs-data`` DataParser (entry point ``nerfstudio.dataparser_configs``)."""
