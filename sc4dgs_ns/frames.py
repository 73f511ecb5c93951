"""Load the frames of a scene from any supported input layout into one :class:`Frames` (RGB, motion masks, times).

Layouts, detected from the path given:

* **image folder**: ``<scene>/images/`` (png/jpg/jpeg, in natural name order: ``frame_2`` before ``frame_10``) and
  optional ``<scene>/masks/`` (png with the same stems, non-zero = moving). A folder that directly holds the images
  works too.
* **video**: a video file (mp4/mov/avi/mkv), or a folder holding exactly one, with optional ``masks/`` beside it
  (matched to the frames in name order). Frames are decoded once into ``<cache_dir>/frames/`` (default
  ``<scene>/sc4dgs/frames/``) so that every frame has an image file.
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
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
from PIL import Image, ImageFile, UnidentifiedImageError

from sc4dgs_ns.calib.config import CALIBRATION_FILE, TRACKS_FILE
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


def load_frames(data: Path, cache_dir: Optional[Path] = None, nerfies_scale: Optional[int] = None) -> Frames:
    """Load a scene from any supported layout (see the module docstring).

    Args:
        data: scene folder, video file, DAVIS root or sequence folder, or nerfies-style dataset folder.
        cache_dir: the output folder, where decoded video frames and converted images go (``<cache_dir>/frames/``);
            default ``<scene>/sc4dgs/``. It may not be the input folder itself.
        nerfies_scale: which ``rgb/<scale>x/`` folder to read; default the highest resolution present.
    """
    data = Path(data)
    if not data.exists():
        raise InputError(f"{data}: not found; give a scene folder (images/), a video file, or a DAVIS/nerfies folder")
    cache_dir = Path(cache_dir) if cache_dir is not None else default_output_dir(data)
    if data.is_file():
        if data.suffix.lower() in VIDEO_EXTENSIONS:
            _check_output_apart(cache_dir, data.parent)
            return _load_video(data, data.parent / "masks", cache_dir)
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
        return _load_video(videos[0], data / "masks", cache_dir)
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


def _stack_masks(paths: list[Path], height: int, width: int) -> np.ndarray:
    masks = np.empty((len(paths), height, width), dtype=bool)  # [N, H, W]
    for i, path in enumerate(paths):
        mask = read_mask(path)
        if mask.shape != (height, width):
            raise InputError(f"{path}: mask size {mask.shape[1]}x{mask.shape[0]} does not match the frames "
                             f"({width}x{height})")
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
                  reference_cameras=_reference_cameras(scene))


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


def _load_video(video: Path, mask_dir: Path, cache_dir: Path) -> Frames:
    frames_dir = cache_dir / "frames"
    stat = video.stat()
    manifest = {"video": str(video.resolve()), "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}
    if not _cache_manifest_matches(frames_dir / "source.json", manifest):
        rgb_list = _decode_video(video)
        _write_frames_dir(frames_dir, rgb_list, [f"{i:05d}" for i in range(len(rgb_list))], manifest)
    paths = _listed_images(frames_dir)
    _check_count(paths, video)
    rgb, _ = _stack_images(paths)  # our own 8-bit RGB PNGs
    masks = None
    if mask_dir.is_dir():
        _refuse_lossy_masks(mask_dir)
        mask_paths = sorted((p for p in mask_dir.iterdir() if p.is_file() and p.suffix.lower() == ".png"),
                            key=lambda p: natural_key(p.name))
        if len(mask_paths) != len(paths):
            extra = len(mask_paths) > len(paths)
            first_bad = mask_paths[len(paths)] if extra else mask_dir / f"{len(mask_paths):05d}.png"
            raise InputError(f"{first_bad}: {len(mask_paths)} masks for {len(paths)} video frames; "
                             "give one mask per frame (matched in name order) or none")
        masks = _stack_masks(mask_paths, rgb.shape[1], rgb.shape[2])
    return Frames(rgb=rgb, masks=masks, times=normalised_times(len(paths)), names=[p.stem for p in paths],
                  image_paths=paths, source=video, reference_cameras=_reference_cameras(video.parent))


def _cache_manifest_matches(manifest_path: Path, manifest: dict, count: Optional[int] = None) -> bool:
    """Whether the frames beside ``manifest_path`` come from the very sources ``manifest`` describes and are all
    there, unchanged since written (``count`` of them when given)."""
    try:
        stored = json.loads(manifest_path.read_text())
        digests = stored.pop("sha256")
        stored_count = stored.pop("count")
    except (OSError, json.JSONDecodeError, UnicodeDecodeError, AttributeError, KeyError):
        return False
    present = _image_files(manifest_path.parent)
    if stored != manifest or stored_count != len(present) or (count is not None and count != len(present)):
        return False
    return isinstance(digests, dict) and all(digests.get(p.name) == sha256_file(p) for p in present)


def _write_frames_dir(frames_dir: Path, rgb_frames, names: list[str], manifest: dict) -> None:
    """Write 8-bit RGB frames ``[H, W, 3]`` as ``<name>.png`` into ``frames_dir`` (replaced as a whole) with
    ``source.json``: ``manifest`` plus the count and SHA-256 of every file."""
    with atomic_dir(frames_dir) as tmp:
        for name, img in zip(names, rgb_frames):
            if not cv2.imwrite(str(tmp / f"{name}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR)):
                raise InputError(f"{frames_dir}: cannot write frame {name}.png; check the disk space and "
                                 "permissions, or give --output elsewhere")
        digests = {f"{name}.png": sha256_file(tmp / f"{name}.png") for name in names}
        write_json_atomic(tmp / "source.json", {**manifest, "count": len(names), "sha256": digests})


def _decode_video(video: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(video))
    if not capture.isOpened():
        raise InputError(f"{video}: cannot open the video (unknown codec or corrupt file); convert it to mp4 (H.264)")
    frames = []
    while True:
        ok, bgr = capture.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    capture.release()
    if not frames:
        raise InputError(f"{video}: no frame could be decoded; check the file plays and re-encode it")
    return frames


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
    masks = None
    for mask_dir in (root / "masks" / f"{scale}x", root / "mask" / f"{scale}x", root / "masks", root / "mask"):
        if mask_dir.is_dir():
            masks = _stack_masks(_masks_by_stem(mask_dir, ids), rgb.shape[1], rgb.shape[2])
            break
    camera_dir = root / "camera"
    return Frames(rgb=rgb, masks=masks, times=times, names=ids,
                  image_paths=_normalised_frames(paths, rgb, exact, cache_dir), source=root,
                  reference_cameras=camera_dir if camera_dir.is_dir() else _reference_cameras(root))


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
