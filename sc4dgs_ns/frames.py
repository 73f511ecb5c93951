"""Load the frames of a scene from any supported input layout into one :class:`Frames` (RGB, motion masks, times).

Layouts, detected from the path given:

* **image folder**: ``<scene>/images/`` (png/jpg/jpeg, in natural name order: ``frame_2`` before ``frame_10``) and
  optional ``<scene>/masks/`` (png with the same stems, non-zero = moving). A folder that directly holds the images
  works too.
* **video**: a video file (mp4/mov/avi/mkv), or a folder holding exactly one, with optional ``masks/`` beside it
  (matched to the frames in name order: one per frame of the video, or one per decoded frame). Frames are decoded
  once into ``<cache_dir>/frames/`` (default ``<scene>/sc4dgs/frames/``) so that every frame has an image file,
  with :class:`VideoOptions`: a target frame rate, at most ``max_frames`` frames evenly spread over the clip, and
  the long side resized to ``max_long_side_px`` (phone footage is 4K). The container's rotation flag is applied
  (a portrait phone clip gives portrait frames). Frames are named after their index in the video (``00042``).
* **DAVIS**: ``JPEGImages/<res>/<seq>/`` + ``Annotations/<res>/<seq>/`` (palette PNGs, non-zero = moving); the path
  is the DAVIS root (holding one sequence) or the sequence folder.
* **nerfies / HyperNeRF / NeRF-DS**: ``rgb/<scale>x/``, ``dataset.json`` (``ids``), optional ``metadata.json``
  (``time_id`` or ``warp_id`` per id, normalised to [0, 1]), ``camera/<id>.json`` reference cameras and optional
  ``mask(s)/<scale>x/``.

Every frame is decoded once, fully, with PIL (the decoder nerfstudio's training loader uses); a truncated or corrupt
file is refused. Frames that the training loader would read differently (16-bit grey, palette, alpha, CMYK, ...) are
converted once to 8-bit RGB PNGs in ``<cache_dir>/frames/`` and those files are the frames' ``image_paths``, so the
calibration and the training see the same pixels. A folder that could be read two ways (frames and a video, ...) is
refused, and so is an output folder given as the input or as the input's own folder.

Bad input raises :class:`~sc4dgs_ns.errors.InputError` naming the file.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
from PIL import Image, ImageFile, UnidentifiedImageError

from sc4dgs_ns.calib.config import CALIBRATION_FILE, TRACKS_FILE, check_settings
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.geometry import normalised_times
from sc4dgs_ns.io_utils import atomic_dir, sha256_file, write_json_atomic

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg")
VIDEO_EXTENSIONS = (".mp4", ".mov", ".avi", ".mkv")
MIN_FRAMES = 3
OUTPUT_DIR_NAME = "sc4dgs"
REFERENCE_CAMERAS_FILE = "gt_transforms.json"
OUTPUT_MARKERS = (CALIBRATION_FILE, TRACKS_FILE)
"""Files only an sc4dgs output folder holds: such a folder is never read as a scene."""
EXACT_MODES = ("RGB", "L")
"""PIL modes whose pixels nerfstudio's loader (``np.array(Image.open(f), dtype=uint8)``) reads as we do."""
MASKS_DIR_NAME = "masks"
"""The given or estimated masks, as ``<output>/masks/<frame name>.png`` (0 = static, 255 = moving; estimated ones
are snapped wider than those the calibration used, see ``MaskEstimatorConfig.calibration_band_fraction``)."""


@dataclass(frozen=True)
class VideoOptions:
    """How a video is decoded into frames. Image folders are read as given: their frames are never resized or
    dropped (resize them beforehand, or train at a lower resolution with nerfstudio's
    ``--pipeline.datamanager.camera-res-scale-factor``)."""

    max_frames: int = 0
    """Keep at most this many frames, evenly spread over the whole clip (first and last frame kept), after the
    target frame rate; 0 keeps every frame."""
    target_fps: float = 0.0
    """Decode at this frame rate (every k-th frame of the container's rate, k from the two rates); 0, or a rate at
    or above the container's, keeps the container's rate."""
    max_long_side_px: int = 960
    """Resize frames whose long side is larger than this (pixels; area interpolation, aspect kept); 0 keeps the
    video's size."""

    def validate(self, prefix: str = "--") -> None:
        """Raise :class:`InputError` naming the first setting that cannot work."""
        check_settings(prefix, [
            (isinstance(self.max_frames, int) and (self.max_frames == 0 or self.max_frames >= MIN_FRAMES),
             "max_frames", f"must be 0 (every frame) or >= {MIN_FRAMES}"),
            (isinstance(self.target_fps, (int, float)) and math.isfinite(self.target_fps) and self.target_fps >= 0,
             "target_fps", "must be 0 (the video's rate) or > 0"),
            (isinstance(self.max_long_side_px, int) and (self.max_long_side_px == 0 or self.max_long_side_px >= 16),
             "max_long_side_px", "must be 0 (no resize) or >= 16"),
        ], self)


@dataclass
class Frames:
    """The frames of one monocular video, in time order."""

    rgb: np.ndarray  # [N, H, W, 3] uint8
    masks: Optional[np.ndarray]  # [N, H, W] bool, True = moving (None: no masks given)
    times: np.ndarray  # [N] float32 in [0, 1]
    names: list[str]  # [N] frame names (image file stems)
    image_paths: list[Path]  # [N] one image file per frame
    source: Path  # the path the frames were loaded from
    reference_cameras: Optional[Path] = None  # gt_transforms.json or nerfies camera/ folder, if present
    mask_paths: Optional[list[Path]] = None  # [N] the given mask file of each frame (read with read_frame_mask)

    def __len__(self) -> int:
        return len(self.rgb)

    @property
    def height(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[2])


def scene_dir(data: Path) -> Path:
    """The scene folder of an input path: the folder itself, or the folder holding a video file."""
    data = Path(data)
    return data.parent if data.is_file() else data


def default_output_dir(data: Path) -> Path:
    """Where the pipeline writes its outputs by default: ``<scene>/sc4dgs/``."""
    return scene_dir(data) / OUTPUT_DIR_NAME


def load_frames(data: Path, cache_dir: Optional[Path] = None, nerfies_scale: Optional[int] = None,
                video: Optional[VideoOptions] = None, progress: bool = False) -> Frames:
    """Load a scene from any supported layout (see the module docstring).

    Args:
        data: scene folder, video file, DAVIS root or sequence folder, or nerfies-style dataset folder.
        cache_dir: the output folder, where decoded video frames and converted images go (``<cache_dir>/frames/``);
            default ``<scene>/sc4dgs/``. It may not be the input folder itself.
        nerfies_scale: which ``rgb/<scale>x/`` folder to read; default the highest resolution present.
        video: how a video is decoded (default :class:`VideoOptions`); unused for image layouts.
        progress: show a progress bar while a video is decoded.
    """
    video = video if video is not None else VideoOptions()
    video.validate()
    data = Path(data)
    if not data.exists():
        raise InputError(f"{data}: not found; give a scene folder (images/), a video file, or a DAVIS/nerfies folder")
    cache_dir = Path(cache_dir) if cache_dir is not None else default_output_dir(data)
    if data.is_file():
        if data.suffix.lower() in VIDEO_EXTENSIONS:
            _check_output_apart(cache_dir, data.parent)
            return _load_video(data, data.parent / "masks", cache_dir, video, progress)
        raise InputError(f"{data}: not a video ({', '.join(VIDEO_EXTENSIONS)}); give a video file or a scene folder")
    markers = [m for m in OUTPUT_MARKERS if (data / m).is_file()]
    if markers:
        raise InputError(f"{data}: an sc4dgs output folder (holds {markers[0]}), not a scene; give the scene folder "
                         "the outputs were made from")
    _check_output_apart(cache_dir, data)
    if data.parent.parent.name == "JPEGImages":
        davis_root = data.parent.parent.parent
        return _load_image_folder(data, data, davis_root / "Annotations" / data.parent.name / data.name, cache_dir)
    videos = sorted(p for p in data.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS)
    if len(videos) > 1:
        raise InputError(f"{data}: holds {len(videos)} videos ({videos[0].name}, {videos[1].name}, ...); "
                         "give one video file as --data")
    flat_images = _image_files(data)
    readings = {
        "images": (data / "images").is_dir(),
        "nerfies": (data / "dataset.json").is_file() or (data / "rgb").is_dir(),
        "davis": (data / "JPEGImages").is_dir(),
        "video": bool(videos),
        "flat": len(flat_images) >= MIN_FRAMES,
    }
    found = [k for k, v in readings.items() if v]
    if len(found) > 1:
        described = {"images": f"the frames in {data / 'images'}", "nerfies": "a nerfies dataset (dataset.json, rgb/)",
                     "davis": "a DAVIS dataset (JPEGImages/)", "video": f"the video {videos[0] if videos else ''}",
                     "flat": f"the {len(flat_images)} images in {data}"}
        raise InputError(f"{data}: ambiguous, it could be read as {described[found[0]]} or as {described[found[1]]}; "
                         f"give the one you mean as --data (a video file directly) or move the other away")
    if readings["images"]:
        _check_output_apart(cache_dir, data / "images")
        return _load_image_folder(data, data / "images", data / "masks", cache_dir)
    if readings["nerfies"]:
        return _load_nerfies(data, nerfies_scale, cache_dir)
    if readings["davis"]:
        return _load_davis_root(data, cache_dir)
    if videos:
        return _load_video(videos[0], data / "masks", cache_dir, video, progress)
    if flat_images:
        return _load_image_folder(data, data, data / "masks", cache_dir)
    raise InputError(f"{data}: no images/ folder, video, DAVIS or nerfies layout found; "
                     "put the frames in images/ (png/jpg)")


def _check_output_apart(output_dir: Path, input_dir: Path) -> None:
    """Refuse an output folder that is an input folder: our outputs would be read as frames by the next run."""
    if output_dir.resolve() == input_dir.resolve():
        raise InputError(f"--output {output_dir}: is the input folder {input_dir}; outputs there would be read as "
                         f"input next time; give another folder (default {input_dir / OUTPUT_DIR_NAME})")


def natural_key(name: str) -> tuple:
    """Sort key putting ``frame_2`` before ``frame_10`` (digit runs compare as numbers, the rest case-folded)."""
    parts = re.split(r"(\d+)", name)
    return tuple(int(t) if i % 2 else t.casefold() for i, t in enumerate(parts)), name


def _image_files(folder: Path) -> list[Path]:
    """The image files of ``folder`` in natural name order (hidden files, e.g. our temporary ones, skipped)."""
    files = [p for p in folder.iterdir()
             if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS and not p.name.startswith(".")]
    return sorted(files, key=lambda p: natural_key(p.name))


def _listed_images(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise InputError(f"{folder}: folder not found; it should hold the frames (png/jpg)")
    files = _image_files(folder)
    if not files:
        raise InputError(f"{folder}: no png/jpg images found; put the frames there")
    return files


def decode_image(path: Path) -> tuple[np.ndarray, bool]:
    """One image file -> (``[H, W, 3]`` uint8 RGB, whether nerfstudio's loader reads these very pixels from it).

    Decoded fully with PIL, truncation being an error (``ImageFile.LOAD_TRUNCATED_IMAGES`` off); 16-bit grey is
    scaled to 8 bits (``round(v / 257)``), palette / alpha / CMYK images are converted to RGB (alpha dropped).
    """
    previous = ImageFile.LOAD_TRUNCATED_IMAGES
    ImageFile.LOAD_TRUNCATED_IMAGES = False
    try:
        with Image.open(path) as img:
            img.load()
            mode = img.mode
            if mode in EXACT_MODES:
                pixels = np.asarray(img)
            elif mode.startswith("I;16") or mode == "I":
                wide = np.asarray(img).astype(np.float64)  # [H, W] 16-bit levels
                pixels = np.clip(np.rint(wide / 257.0), 0, 255).astype(np.uint8)
            elif mode == "F":
                raise InputError(f"{path}: floating-point image; convert the frames to 8-bit PNG or JPEG")
            else:
                pixels = np.asarray(img.convert("RGB"))
    except (OSError, SyntaxError, UnidentifiedImageError, ValueError) as exc:
        raise InputError(f"{path}: unreadable, truncated or corrupt image ({exc}); replace or remove it") from None
    finally:
        ImageFile.LOAD_TRUNCATED_IMAGES = previous
    if pixels.ndim == 2:
        pixels = np.repeat(pixels[:, :, None], 3, axis=2)
    return np.ascontiguousarray(pixels, dtype=np.uint8), mode in EXACT_MODES


def read_mask(path: Path) -> np.ndarray:
    """One mask PNG -> ``[H, W]`` bool, True where non-zero (palette PNGs: non-zero palette index)."""
    try:
        with Image.open(path) as img:
            if img.mode == "P":
                index = np.asarray(img)
            else:
                index = np.asarray(img.convert("RGB") if img.mode in ("RGBA", "LA", "PA") else img)
    except (OSError, UnidentifiedImageError, SyntaxError):
        raise InputError(f"{path}: unreadable or corrupt mask image; replace or remove it") from None
    return index.reshape(index.shape[0], index.shape[1], -1).any(axis=-1)


def fit_mask(mask: np.ndarray, height: int, width: int) -> np.ndarray:
    """A mask ``[h, w]`` bool resized to ``[height, width]``: a pixel is moving when any part of it was (area
    interpolation, then > 0), so that shrinking never turns a moving pixel static."""
    if mask.shape == (height, width):
        return mask
    resized = cv2.resize(mask.astype(np.uint8) * 255, (width, height), interpolation=cv2.INTER_AREA)
    return resized > 0


def read_frame_mask(path: Path, height: int, width: int) -> np.ndarray:
    """The motion mask ``[height, width]`` bool of one frame from its mask file: :func:`read_mask`, resized with
    :func:`fit_mask` when the file has another size (a video's masks given at the size of the video, before its
    frames were resized). What the calibration and the training both read."""
    return fit_mask(read_mask(path), height, width)


def _stack_images(paths: list[Path]) -> tuple[np.ndarray, bool]:
    """Decode ``paths`` -> (``[N, H, W, 3]`` uint8, whether every file reads the same in nerfstudio's loader)."""
    first, exact = decode_image(paths[0])
    rgb = np.empty((len(paths), *first.shape), dtype=np.uint8)  # [N, H, W, 3]
    rgb[0] = first
    for i, path in enumerate(paths[1:], start=1):
        img, img_exact = decode_image(path)
        if img.shape != first.shape:
            raise InputError(f"{path}: size {img.shape[1]}x{img.shape[0]} differs from {paths[0].name} "
                             f"({first.shape[1]}x{first.shape[0]}); all frames must have one size")
        rgb[i] = img
        exact = exact and img_exact
    return rgb, exact


def _normalised_frames(paths: list[Path], rgb: np.ndarray, exact: bool, cache_dir: Path) -> list[Path]:
    """The files training should read: ``paths`` themselves when nerfstudio decodes them as ``rgb`` [N, H, W, 3],
    else 8-bit RGB PNG copies written once into ``<cache_dir>/frames/`` (reused while the sources are unchanged)."""
    if exact:
        return list(paths)
    frames_dir = cache_dir / "frames"
    manifest = {"converted": [[str(p.resolve()), p.stat().st_size, p.stat().st_mtime_ns] for p in paths]}
    if not _cache_manifest_matches(frames_dir / "source.json", manifest, len(paths)):
        _write_frames_dir(frames_dir, rgb, [p.stem for p in paths], manifest)
    return [frames_dir / f"{p.stem}.png" for p in paths]


def _check_count(paths: list[Path], source: Path) -> None:
    if len(paths) < MIN_FRAMES:
        raise InputError(f"{source}: only {len(paths)} frame(s); at least {MIN_FRAMES} are needed")


def _stack_masks(paths: list[Path], height: int, width: int,
                 source_size: Optional[tuple[int, int]] = None) -> np.ndarray:
    """Masks ``[N, H, W]`` bool of ``paths``, at the frames' size or, for a resized video, at its ``source_size``
    (width, height; then fitted with :func:`fit_mask`)."""
    masks = np.empty((len(paths), height, width), dtype=bool)  # [N, H, W]
    for i, path in enumerate(paths):
        mask = read_mask(path)
        if source_size is not None and mask.shape == (source_size[1], source_size[0]):
            mask = fit_mask(mask, height, width)
        if mask.shape != (height, width):
            also = "" if source_size is None or tuple(source_size) == (width, height) else \
                f" or the video ({source_size[0]}x{source_size[1]})"
            raise InputError(f"{path}: mask size {mask.shape[1]}x{mask.shape[0]} does not match the frames "
                             f"({width}x{height}){also}")
        masks[i] = mask
    return masks


def _masks_by_stem(mask_dir: Path, names: list[str]) -> Optional[list[Path]]:
    """Mask files for frame ``names`` in ``mask_dir`` (None if the folder is absent); every frame needs one."""
    if not mask_dir.is_dir():
        return None
    _refuse_lossy_masks(mask_dir)
    available = {p.stem: p for p in mask_dir.iterdir() if p.is_file() and p.suffix.lower() == ".png"}
    extra = sorted(set(available) - set(names))
    if extra:
        raise InputError(f"{available[extra[0]]}: mask without a frame of the same name; "
                         f"masks must match the frames one to one ({len(available)} masks, {len(names)} frames)")
    for name in names:
        if name not in available:
            raise InputError(f"{mask_dir / (name + '.png')}: mask missing for frame '{name}' "
                             f"({len(available)} masks, {len(names)} frames); give one mask per frame or none")
    return [available[name] for name in names]


def _refuse_lossy_masks(mask_dir: Path) -> None:
    """Masks must be PNG: JPEG artefacts turn the still background around the mask edges into "moving" pixels."""
    lossy = sorted((p for p in mask_dir.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS
                    and p.suffix.lower() != ".png"), key=lambda p: natural_key(p.name))
    if lossy:
        raise InputError(f"{lossy[0]}: masks must be PNG (JPEG artefacts mark still pixels as moving); "
                         f"save the {len(lossy)} mask(s) of {mask_dir} as .png")


def _reference_cameras(folder: Path) -> Optional[Path]:
    path = folder / REFERENCE_CAMERAS_FILE
    return path if path.is_file() else None


def _load_image_folder(scene: Path, image_dir: Path, mask_dir: Path, cache_dir: Path) -> Frames:
    paths = _listed_images(image_dir)
    _check_count(paths, image_dir)
    names = [p.stem for p in paths]
    if len(set(names)) != len(names):
        twice = next(n for n in names if names.count(n) > 1)
        raise InputError(f"{image_dir}: two frames named '{twice}' (e.g. .png and .jpg); keep one file per frame")
    mask_paths = _masks_by_stem(mask_dir, names)
    rgb, exact = _stack_images(paths)
    masks = None if mask_paths is None else _stack_masks(mask_paths, rgb.shape[1], rgb.shape[2])
    return Frames(rgb=rgb, masks=masks, times=normalised_times(len(paths)), names=names,
                  image_paths=_normalised_frames(paths, rgb, exact, cache_dir), source=scene,
                  reference_cameras=_reference_cameras(scene), mask_paths=mask_paths)


def _load_davis_root(root: Path, cache_dir: Path) -> Frames:
    jpeg_root = root / "JPEGImages"
    resolutions = sorted(p for p in jpeg_root.iterdir() if p.is_dir())
    if not resolutions:
        raise InputError(f"{jpeg_root}: no resolution folder (e.g. 480p) found")
    names = [p.name for p in resolutions]
    res_dir = jpeg_root / "480p" if "480p" in names else resolutions[0]
    sequences = sorted(p for p in res_dir.iterdir() if p.is_dir())
    if len(sequences) != 1:
        found = ", ".join(p.name for p in sequences[:3]) or "none"
        raise InputError(f"{res_dir}: {len(sequences)} sequences ({found}); give one sequence folder as --data, "
                         f"e.g. {res_dir / 'SEQUENCE'}")
    seq = sequences[0]
    frames = _load_image_folder(seq, seq, root / "Annotations" / res_dir.name / seq.name, cache_dir)
    frames.source = root
    frames.reference_cameras = _reference_cameras(root)
    return frames


def _load_video(video: Path, mask_dir: Path, cache_dir: Path, options: VideoOptions, progress: bool) -> Frames:
    frames_dir = cache_dir / "frames"
    stat = video.stat()
    manifest = {"video": str(video.resolve()), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns,
                "max_frames": options.max_frames, "target_fps": float(options.target_fps),
                "max_long_side_px": options.max_long_side_px}
    summary = _decoded_summary(frames_dir / "source.json")
    if summary is None or not _cache_manifest_matches(frames_dir / "source.json", manifest):
        decoded = decode_video(video, options, progress)
        _write_frames_dir(frames_dir, decoded.rgb, [f"{i:05d}" for i in decoded.indices], manifest,
                          decoded=decoded.summary())
        if progress:
            from rich.console import Console

            Console().print(f"[bold]frames[/bold]: {decoded.describe()}, in {frames_dir}")
        summary = decoded.summary()
    indices = np.asarray(summary["indices"], dtype=np.int64)  # [N] frame index in the video
    paths = [frames_dir / f"{i:05d}.png" for i in indices]
    _check_count(paths, video)
    rgb, _ = _stack_images(paths)  # our own 8-bit RGB PNGs
    mask_paths = _video_mask_files(mask_dir, indices, int(summary["source_frames"]))
    masks = None if mask_paths is None else _stack_masks(mask_paths, rgb.shape[1], rgb.shape[2],
                                                         source_size=tuple(summary["source_size"]))
    return Frames(rgb=rgb, masks=masks, times=_index_times(indices), names=[p.stem for p in paths],
                  image_paths=paths, source=video, reference_cameras=_reference_cameras(video.parent),
                  mask_paths=mask_paths)


def _decoded_summary(manifest_path: Path) -> Optional[dict]:
    """What the decoding of a video wrote into its ``source.json`` (:meth:`DecodedVideo.summary`); None when the
    file is absent, unreadable or not a video's."""
    try:
        summary = json.loads(manifest_path.read_text())["decoded"]
        valid = (len(summary["indices"]) > 0 and all(isinstance(i, int) for i in summary["indices"])
                 and isinstance(summary["source_frames"], int) and len(summary["source_size"]) == 2)
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError):
        return None
    return summary if valid else None


def _index_times(indices: np.ndarray) -> np.ndarray:
    """Times ``[N]`` float32 in [0, 1] of frames at video frame ``indices`` ``[N]`` (a constant frame rate)."""
    span = indices[-1] - indices[0]
    return ((indices - indices[0]) / span).astype(np.float32) if span > 0 else normalised_times(len(indices))


def _video_mask_files(mask_dir: Path, indices: np.ndarray, source_frames: int) -> Optional[list[Path]]:
    """The given mask of each decoded frame: ``mask_dir``'s PNGs in name order are one per frame of the video
    (``source_frames``; picked at ``indices``) or one per decoded frame. None without ``mask_dir``."""
    if not mask_dir.is_dir():
        return None
    _refuse_lossy_masks(mask_dir)
    files = sorted((p for p in mask_dir.iterdir() if p.is_file() and p.suffix.lower() == ".png"),
                   key=lambda p: natural_key(p.name))
    if len(files) == source_frames:
        return [files[i] for i in indices]
    if len(files) == len(indices):
        return files
    counts = f"{source_frames} video frames" if source_frames == len(indices) else \
        f"{source_frames} video frames, {len(indices)} decoded"
    first_bad = files[len(indices)] if len(files) > len(indices) else mask_dir / f"{len(files):05d}.png"
    raise InputError(f"{first_bad}: {len(files)} masks for {counts}; give one mask per frame (matched in name "
                     "order) or none")


def _cache_manifest_matches(manifest_path: Path, manifest: dict, count: Optional[int] = None) -> bool:
    """Whether the frames beside ``manifest_path`` come from the very sources ``manifest`` describes and are all
    there, unchanged since written (``count`` of them when given)."""
    try:
        stored = json.loads(manifest_path.read_text())
        digests = stored.pop("sha256")
        stored_count = stored.pop("count")
        stored.pop("decoded", None)
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, AttributeError, KeyError):
        return False
    present = _image_files(manifest_path.parent)
    if stored != manifest or stored_count != len(present) or (count is not None and count != len(present)):
        return False
    return isinstance(digests, dict) and all(digests.get(p.name) == sha256_file(p) for p in present)


def _write_frames_dir(frames_dir: Path, rgb_frames, names: list[str], manifest: dict,
                      decoded: Optional[dict] = None) -> None:
    """Write 8-bit RGB frames ``[H, W, 3]`` as ``<name>.png`` into ``frames_dir`` (replaced as a whole) with
    ``source.json``: ``manifest`` plus the count and SHA-256 of every file (and ``decoded``: what a video's
    decoding found, not part of the cache key)."""
    with atomic_dir(frames_dir) as tmp:
        for name, img in zip(names, rgb_frames):
            if not cv2.imwrite(str(tmp / f"{name}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise InputError(f"{frames_dir}: cannot write frame {name}.png; check the disk space and "
                                 "permissions, or give --output elsewhere")
        digests = {f"{name}.png": sha256_file(tmp / f"{name}.png") for name in names}
        extra = {"decoded": decoded} if decoded is not None else {}
        write_json_atomic(tmp / "source.json", {**manifest, "count": len(names), "sha256": digests, **extra})


@dataclass
class DecodedVideo:
    """The frames kept from one video and what the container said about it."""

    rgb: list[np.ndarray]  # [N] frames [H, W, 3] uint8 RGB, resized
    indices: np.ndarray  # [N] int, index of each kept frame in the video
    source_frames: int  # frames in the video
    fps: float  # the container's frame rate (0 when it gives none)
    source_size: tuple[int, int]  # (width, height) of the decoded frames before resizing, rotation applied
    rotation_deg: int  # the container's rotation flag (applied to the frames)

    def summary(self) -> dict:
        return {"indices": [int(i) for i in self.indices], "source_frames": self.source_frames, "fps": self.fps,
                "source_size": list(self.source_size), "rotation_deg": self.rotation_deg}

    def describe(self) -> str:
        """One line: what was decoded from what (``--max-frames``, ``--target-fps``, ``--max-long-side-px``)."""
        height, width = self.rgb[0].shape[:2]
        rate = f" at {self.fps:.4g} fps" if self.fps > 0 else ""
        rotated = f", rotated {self.rotation_deg} deg (the video's flag)" if self.rotation_deg else ""
        size = f"{width}x{height}"
        if (width, height) != self.source_size:
            size = f"{self.source_size[0]}x{self.source_size[1]} resized to {size}"
        return f"{len(self.rgb)} of {self.source_frames} video frames{rate}{rotated}, {size}"


def select_frame_indices(num_frames: int, fps: float, target_fps: float, max_frames: int) -> np.ndarray:
    """Indices ``[M]`` of the frames to keep of a ``num_frames`` video at ``fps``: every ``fps / target_fps``-th
    frame (rounded to the nearest frame; all of them when ``target_fps`` is 0, at or above ``fps``, or ``fps`` is
    unknown), then at most ``max_frames`` (0: no limit) of those, evenly spread with the first and last kept."""
    indices = np.arange(num_frames)
    if target_fps > 0 and fps > target_fps:
        step = fps / target_fps  # source frames per kept frame, > 1
        indices = np.unique(np.rint(np.arange(0.0, num_frames - 0.5, step)).astype(np.int64))
        indices = indices[indices < num_frames]
    if 0 < max_frames < len(indices):
        indices = indices[np.unique(np.rint(np.linspace(0, len(indices) - 1, max_frames)).astype(np.int64))]
    return indices


def resized_size(width: int, height: int, max_long_side_px: int) -> tuple[int, int]:
    """(width, height) with the long side at most ``max_long_side_px`` (0: unchanged), aspect kept."""
    long_side = max(width, height)
    if max_long_side_px <= 0 or long_side <= max_long_side_px:
        return width, height
    scale = max_long_side_px / long_side
    return max(1, round(width * scale)), max(1, round(height * scale))


def _open_video(video: Path) -> cv2.VideoCapture:
    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise InputError(f"{video}: cannot open the video (unknown codec or corrupt file); convert it to mp4 (H.264)")
    capture.set(cv2.CAP_PROP_ORIENTATION_AUTO, 1)  # OpenCV's default with FFmpeg, made explicit
    return capture


def _decode_pass(video: Path, keep: set[int], max_long_side_px: int, progress: bool, expected: int):
    """Read ``video`` once: (the frames whose index is in ``keep``, RGB, resized, their indices, the number of
    frames in the stream, the frames' size before resizing). The other frames are grabbed without being converted,
    and each kept frame is resized as it comes, so a 4K clip is never held in memory."""
    from rich.progress import Progress

    rgb, kept, source_size, index = [], [], (0, 0), 0
    capture = _open_video(video)
    try:
        with Progress(transient=True, disable=not progress) as bar:
            task = bar.add_task(f"decoding {video.name}", total=expected or None)
            while capture.grab():
                if index in keep:
                    ok, bgr = capture.retrieve()
                    if not ok:
                        raise InputError(f"{video}: frame {index} cannot be decoded; check the file plays and "
                                         "re-encode it")
                    source_size = (bgr.shape[1], bgr.shape[0])
                    size = resized_size(*source_size, max_long_side_px)
                    if size != source_size:
                        bgr = cv2.resize(bgr, size, interpolation=cv2.INTER_AREA)
                    rgb.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
                    kept.append(index)
                index += 1
                bar.update(task, completed=index)
    finally:
        capture.release()
    return rgb, kept, index, source_size


def decode_video(video: Path, options: VideoOptions, progress: bool = False) -> DecodedVideo:
    """Decode the frames of ``video`` that ``options`` keep (:func:`select_frame_indices`), resized
    (:func:`resized_size`), as RGB. The selection uses the container's frame count; when the stream holds another
    number of frames (or the container gives none), the selection is made again on the true count and the video
    read a second time."""
    capture = _open_video(video)
    fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
    count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    rotation = int(capture.get(cv2.CAP_PROP_ORIENTATION_META) or 0)
    capture.release()
    fps = fps if math.isfinite(fps) and fps > 0 else 0.0
    if count <= 0:  # no count in the container: count the frames first
        count = _decode_pass(video, set(), options.max_long_side_px, progress, 0)[2]
    indices = select_frame_indices(count, fps, options.target_fps, options.max_frames)
    rgb, kept, seen, source_size = _decode_pass(video, set(indices.tolist()), options.max_long_side_px, progress,
                                                count)
    if seen != count:
        count = seen
        indices = select_frame_indices(count, fps, options.target_fps, options.max_frames)
        if kept != indices.tolist():
            rgb, kept, seen, source_size = _decode_pass(video, set(indices.tolist()), options.max_long_side_px,
                                                        progress, count)
    if not rgb:
        raise InputError(f"{video}: no frame could be decoded; check the file plays and re-encode it")
    return DecodedVideo(rgb=rgb, indices=np.asarray(kept, dtype=np.int64), source_frames=count, fps=fps,
                        source_size=source_size, rotation_deg=rotation)


def _load_nerfies(root: Path, scale: Optional[int], cache_dir: Path) -> Frames:
    rgb_root = root / "rgb"
    scales = {}
    if rgb_root.is_dir():
        for p in rgb_root.iterdir():
            if p.is_dir() and p.name.endswith("x") and p.name[:-1].isdigit():
                scales[int(p.name[:-1])] = p
    if not scales:
        raise InputError(f"{rgb_root}: no rgb/<scale>x/ folder (e.g. rgb/2x) found")
    if scale is None:
        scale = min(scales)
    if scale not in scales:
        raise InputError(f"nerfies_scale={scale}: {rgb_root} has scales {sorted(scales)}; pick one of them")
    image_dir = scales[scale]
    dataset_path = root / "dataset.json"
    ids = _read_json(dataset_path).get("ids")
    if not isinstance(ids, list) or not ids:
        raise InputError(f"{dataset_path}: no 'ids' list; a nerfies dataset.json lists the frame ids")
    ids = [str(i) for i in ids]
    available = {p.stem: p for p in _listed_images(image_dir)}
    missing = [i for i in ids if i not in available]
    if missing:
        raise InputError(f"{image_dir / (missing[0] + '.png')}: image missing for id '{missing[0]}' of {dataset_path}")
    raw_times = np.arange(len(ids), dtype=np.float64)
    metadata_path = root / "metadata.json"
    if metadata_path.is_file():
        metadata = _read_json(metadata_path)
        try:
            raw_times = np.array([float(metadata[i]["time_id"] if "time_id" in metadata[i] else metadata[i]["warp_id"])
                                  for i in ids])
        except (KeyError, TypeError, AttributeError, ValueError):
            raise InputError(f"{metadata_path}: every id needs a 'time_id' or 'warp_id'") from None
        order = np.argsort(raw_times, kind="stable")
        ids, raw_times = [ids[k] for k in order], raw_times[order]
    paths = [available[i] for i in ids]
    _check_count(paths, image_dir)
    rgb, exact = _stack_images(paths)
    span = raw_times.max() - raw_times.min()
    times = ((raw_times - raw_times.min()) / span).astype(np.float32) if span > 0 else normalised_times(len(ids))
    masks, mask_paths = None, None
    for mask_dir in (root / "masks" / f"{scale}x", root / "mask" / f"{scale}x", root / "masks", root / "mask"):
        if mask_dir.is_dir():
            mask_paths = _masks_by_stem(mask_dir, ids)
            masks = _stack_masks(mask_paths, rgb.shape[1], rgb.shape[2])
            break
    camera_dir = root / "camera"
    return Frames(rgb=rgb, masks=masks, times=times, names=ids,
                  image_paths=_normalised_frames(paths, rgb, exact, cache_dir), source=root,
                  reference_cameras=camera_dir if camera_dir.is_dir() else _reference_cameras(root),
                  mask_paths=mask_paths)


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    return data
