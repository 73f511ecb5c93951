"""Pictures of structural points: the points (colour = 3D point id) with short trails over the frames, as a contact
sheet ``tracks.png`` and a video ``tracks.mp4``."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, TYPE_CHECKING

import cv2
import numpy as np

from sc4dgs_ns.frames import Frames
from sc4dgs_ns.geometry import to_opencv_pixels
from sc4dgs_ns.io_utils import atomic_path

if TYPE_CHECKING:  # extract.py draws its pictures with this module: no import back at run time
    from sc4dgs_ns.spe.extract import StructuralPoints

TRAIL_FRAMES = 6
SUBPIXEL_BITS = 4  # cv2 drawing with fractional coordinates


HUE_TABLE = cv2.cvtColor(np.stack([np.arange(180, dtype=np.uint8), np.full(180, 220, np.uint8),
                                    np.full(180, 255, np.uint8)], axis=-1)[None], cv2.COLOR_HSV2RGB)[0]  # [180, 3]


def id_colors(ids: np.ndarray) -> np.ndarray:
    """A distinct, stable colour per id: ``[P]`` int -> ``[P, 3]`` uint8 RGB (golden-ratio hues)."""
    hue = ((np.asarray(ids, dtype=np.float64) * 0.6180339887) % 1.0 * 180).astype(np.int64)  # OpenCV hue 0..179
    return HUE_TABLE[hue]


def _fixed_point(xy: np.ndarray) -> np.ndarray:
    return np.rint(to_opencv_pixels(xy) * (1 << SUBPIXEL_BITS)).astype(np.int32)


def draw_frame(frames: Frames, points: StructuralPoints, index: int, radius_px: int = 2) -> np.ndarray:
    """Frame ``index`` ``[H, W, 3]`` uint8 RGB with the moving area tinted red, its points and their trails."""
    img = frames.rgb[index].copy()
    if frames.masks is not None:
        tint = np.array([255, 0, 0], dtype=np.float32)
        mask = frames.masks[index]
        img[mask] = (0.6 * img[mask] + 0.4 * tint).astype(np.uint8)
    ids = points.point_ids[index]
    valid = ids >= 0
    ids, xy = ids[valid], points.points_2d[index][valid]
    colors = id_colors(ids)
    history = [dict(zip(points.point_ids[f].tolist(), points.points_2d[f])) for f in
               range(max(0, index - TRAIL_FRAMES), index)]
    for pid, p, color in zip(ids.tolist(), xy, colors.tolist()):
        trail = [h[pid] for h in history if pid in h] + [p]
        if len(trail) > 1:
            cv2.polylines(img, [_fixed_point(np.asarray(trail))[:, None]], False, color, 1, cv2.LINE_AA,
                          shift=SUBPIXEL_BITS)
        centre = tuple(_fixed_point(p).tolist())
        cv2.circle(img, centre, (radius_px + 1) << SUBPIXEL_BITS, (0, 0, 0), -1, cv2.LINE_AA, shift=SUBPIXEL_BITS)
        cv2.circle(img, centre, radius_px << SUBPIXEL_BITS, color, -1, cv2.LINE_AA, shift=SUBPIXEL_BITS)
    return img


def labelled_grid(num_frames: int, width: int, height: int, tile: Callable[[int], np.ndarray],
                  label: Callable[[int], str], max_frames: int = 12, columns: int = 4,
                  max_width_px: int = 1600) -> np.ndarray:
    """Up to ``max_frames`` evenly spaced frames of ``num_frames``, each drawn by ``tile(index)`` (``[height, width,
    3]`` uint8 RGB) and captioned ``label(index)``, in a grid ``[rows * h, columns * w, 3]`` uint8 at most
    ``max_width_px`` wide."""
    picks = np.unique(np.linspace(0, num_frames - 1, min(max_frames, num_frames)).round().astype(int))
    columns = min(columns, len(picks))
    scale = min(1.0, max_width_px / (columns * width))
    tile_w, tile_h = max(1, int(width * scale)), max(1, int(height * scale))
    rows = -(-len(picks) // columns)
    sheet = np.zeros((rows * tile_h, columns * tile_w, 3), dtype=np.uint8)
    for k, index in enumerate(picks):
        small = cv2.resize(tile(int(index)), (tile_w, tile_h), interpolation=cv2.INTER_AREA)
        text = label(int(index))
        cv2.putText(small, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(small, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        r, c = divmod(k, columns)
        sheet[r * tile_h:(r + 1) * tile_h, c * tile_w:(c + 1) * tile_w] = small
    return sheet


def contact_sheet(frames: Frames, points: StructuralPoints, max_frames: int = 12, columns: int = 4,
                  max_width_px: int = 1600) -> np.ndarray:
    """Evenly spaced annotated frames in a grid ``[rows * h, columns * w, 3]`` uint8 RGB, labelled with name/count."""
    counts = points.counts()
    return labelled_grid(len(frames), frames.width, frames.height, lambda i: draw_frame(frames, points, i),
                         lambda i: f"{frames.names[i]}  {counts[i]} pts", max_frames, columns, max_width_px)


def write_track_pictures(frames: Frames, points: StructuralPoints, output_dir: Path, fps: float = 10.0,
                         video: bool = True) -> list[Path]:
    """Write ``tracks.png`` (contact sheet) and, if ``video``, ``tracks.mp4`` into ``output_dir`` (atomically)."""
    output_dir = Path(output_dir)
    sheet_path = output_dir / "tracks.png"
    with atomic_path(sheet_path) as tmp:
        if not cv2.imwrite(str(tmp), cv2.cvtColor(contact_sheet(frames, points), cv2.COLOR_RGB2BGR)):
            raise OSError(f"{sheet_path}: could not write the contact sheet")
    written = [sheet_path]
    if video:
        video_path = output_dir / "tracks.mp4"
        with atomic_path(video_path) as tmp:
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (frames.width, frames.height))
            if not writer.isOpened():
                raise OSError(f"{video_path}: no mp4 encoder available in OpenCV")
            for i in range(len(frames)):
                writer.write(cv2.cvtColor(draw_frame(frames, points, i), cv2.COLOR_RGB2BGR))
            writer.release()
        written.append(video_path)
    return written
