"""Structural points extraction (the paper's Algorithm 1) -> :class:`StructuralPoints` / ``tracks.npz``.

Frames are visited in order. A frame on which fewer than ``num`` (``reseed_threshold``) credited points survive first
looks again for the points lost in the last frames (``reidentify``, :mod:`sc4dgs_ns.spe.reidentify`: a point found
again keeps its id and is tracked on from there), then gets new ones: its candidates (Canny edges ∩ local maxima of
the summed RGB gradient magnitude, minus the dilated motion mask) are drawn in a seeded random order (with masks,
an order of pixels that does not depend on the mask, :func:`pixel_priorities`), spaced by ``min_distance_px`` (a
faint frame fills up with the candidates of Canny thresholds relative to its contrast, ``canny_adaptive_quantile``,
then, on a frame narrower than ``small_frame_width_px``, with Shi-Tomasi corners, ``corner_fill_quality``), kept only
if they survive into the next frame, and given new indices ``H .. H + k - 1`` into the shared 3D points
(``k = min(num, tau - survivors)``). The tracker follows them forward; a point loses its credit for good at the first
frame where it is invisible, leaves the image or lands on the dilated mask. Finally 3D points seen in fewer than two
frames are dropped and ids renumbered.
"""

from __future__ import annotations

import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import cv2
import numpy as np
from rich.console import Console
from rich.progress import track as progress_track

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.frames import Frames, VideoOptions, default_output_dir, load_frames
from sc4dgs_ns.io_utils import save_npz_atomic
from sc4dgs_ns.spe.candidates import (contrast_thresholds, corner_candidates, dilate_mask,
                                      structural_candidates)
from sc4dgs_ns.spe.config import TRACKS_FILE, SpeConfig
from sc4dgs_ns.spe.reidentify import (ReidOptions, Sightings, first_patches, grey_and_gradients,
                                      on_epipolar_lines, reidentify)
from sc4dgs_ns.spe.trackers import Tracker, make_tracker

logger = logging.getLogger(__name__)

TRACKS_KEYS = ("points_2d", "point_ids", "num_points", "image_size", "frame_names", "times", "config_json")


@dataclass
class StructuralPoints:
    """Per-frame 2D structural points, each tied to one of ``num_points`` shared 3D points (``tracks.npz``)."""

    points_2d: np.ndarray  # [N, tau, 2] float32 (x, y), project pixel convention (centre +0.5), -1 = empty
    point_ids: np.ndarray  # [N, tau] int32 index into the H 3D points, -1 = empty
    num_points: int  # H
    image_size: tuple[int, int]  # (W, H)
    frame_names: list[str]  # [N]
    times: np.ndarray  # [N] float32 in [0, 1]
    config_json: str  # the SpeConfig that made it

    def __len__(self) -> int:
        return len(self.point_ids)

    def counts(self) -> np.ndarray:
        """Points per frame ``[N]``."""
        return (self.point_ids >= 0).sum(axis=1)

    def observations(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Flat observations: frame index ``[M]``, 3D point id ``[M]``, pixel ``[M, 2]``."""
        frame, slot = np.nonzero(self.point_ids >= 0)
        return frame, self.point_ids[frame, slot], self.points_2d[frame, slot]

    def save(self, path: Path) -> Path:
        """Write ``tracks.npz`` atomically (keys as in docs/DEVELOPING.md)."""
        return save_npz_atomic(
            path, points_2d=self.points_2d.astype(np.float32), point_ids=self.point_ids.astype(np.int32),
            num_points=np.int64(self.num_points), image_size=np.asarray(self.image_size, dtype=np.int64),
            frame_names=np.asarray(self.frame_names, dtype=str), times=self.times.astype(np.float32),
            config_json=np.asarray(self.config_json))

    @classmethod
    def load(cls, path: Path) -> "StructuralPoints":
        """Read a ``tracks.npz`` written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise InputError(f"{path}: not found; run sc4dgs-spe first")
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files if k in TRACKS_KEYS}
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise InputError(f"{path}: not a readable tracks.npz ({exc}); re-run sc4dgs-spe") from None
        missing = [k for k in TRACKS_KEYS if k not in arrays]
        if missing:
            raise InputError(f"{path}: missing '{missing[0]}'; re-run sc4dgs-spe to rewrite it")
        return cls(points_2d=arrays["points_2d"].astype(np.float32), point_ids=arrays["point_ids"].astype(np.int32),
                   num_points=int(arrays["num_points"]), image_size=tuple(int(v) for v in arrays["image_size"]),
                   frame_names=[str(n) for n in arrays["frame_names"]], times=arrays["times"].astype(np.float32),
                   config_json=str(arrays["config_json"]))


def pixel_priorities(seed: int, frame: int, width: int, height: int) -> np.ndarray:
    """``[H, W]`` float64 in [0, 1): the random order in which a masked frame's candidates are drawn, one value per
    pixel seeded by ``seed`` and the ``frame`` index. The order does not depend on the mask, so a slightly different
    motion mask only removes the candidates it covers and leaves the other picks as they were (a permutation of the
    candidate list reshuffles every pick of the frame and of the frames after it: a 2 px wider mask moved a
    calibration's focal by 5 %)."""
    return np.random.default_rng((seed, frame)).random((height, width))


def spaced_random_subset(candidates: np.ndarray, existing: np.ndarray, count: int, min_distance: float,
                         priority: np.ndarray | np.random.Generator) -> np.ndarray:
    """Up to ``count`` rows of ``candidates`` ``[M, 2]`` (pixel centres), each at least ``min_distance`` from the
    ``existing`` points ``[E, 2]`` and from the rows picked before it -> ``[K, 2]``, tried in the order of
    ``priority``: the ``[H, W]`` values of :func:`pixel_priorities` (lowest first) or a generator drawing a
    permutation of the list."""
    if isinstance(priority, np.random.Generator):
        order = priority.permutation(len(candidates))
    else:
        cols = np.clip(np.floor(candidates[:, 0]).astype(np.int64), 0, priority.shape[1] - 1)  # pixel j: [j, j + 1)
        rows = np.clip(np.floor(candidates[:, 1]).astype(np.int64), 0, priority.shape[0] - 1)
        order = np.argsort(priority[rows, cols], kind="stable")
    if min_distance <= 0:
        return candidates[order[:count]]
    cell = min_distance  # grid of occupied cells: only the 3 x 3 neighbourhood needs checking
    grid: dict[tuple[int, int], list[np.ndarray]] = {}

    def add(p: np.ndarray) -> None:
        grid.setdefault((int(p[0] // cell), int(p[1] // cell)), []).append(p)

    def free(p: np.ndarray) -> bool:
        cx, cy = int(p[0] // cell), int(p[1] // cell)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for q in grid.get((cx + dx, cy + dy), ()):
                    if (p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 < min_distance ** 2:
                        return False
        return True

    for p in existing:
        add(p)
    picked = []
    for k in order:
        if len(picked) == count:
            break
        if free(candidates[k]):
            picked.append(k)
            add(candidates[k])
    return candidates[np.asarray(picked, dtype=np.int64)]


def credit_span(tracks: np.ndarray, visible: np.ndarray, moving: Optional[np.ndarray], width: int,
                height: int) -> np.ndarray:
    """Frames ``[K]`` each point keeps its credit from the first frame of ``tracks`` ``[L, K, 2]`` / ``visible``
    ``[L, K]`` on (``moving`` ``[L, H, W]`` dilated masks or None): the run of leading frames with credit."""
    length, k = visible.shape
    frame = np.repeat(np.arange(length), k)  # [L * K]
    xy = tracks.reshape(-1, 2)  # [L * K, 2]
    ok = visible.reshape(-1) & (xy[:, 0] >= 0) & (xy[:, 0] < width) & (xy[:, 1] >= 0) & (xy[:, 1] < height)
    if moving is not None:
        cols = np.clip(np.floor(xy[:, 0]).astype(np.int64), 0, width - 1)  # pixel j covers [j, j + 1)
        rows = np.clip(np.floor(xy[:, 1]).astype(np.int64), 0, height - 1)
        ok &= ~moving[frame, rows, cols]
    ok = ok.reshape(length, k)
    return np.where(ok.all(axis=0), length, np.argmin(ok, axis=0))


def point_budget(config: SpeConfig, width: int, height: int) -> tuple[int, int]:
    """(tau, num) for frames of ``width`` x ``height`` pixels: ``points_per_frame`` and ``reseed_threshold``, grown
    in proportion where ``points_per_megapixel`` asks for more."""
    scale = max(1.0, config.points_per_megapixel * width * height / 1e6 / config.points_per_frame)
    return int(round(config.points_per_frame * scale)), int(round(config.reseed_threshold * scale))


def extract_structural_points(frames: Frames, config: SpeConfig, tracker: Optional[Tracker] = None,
                              progress: bool = True) -> StructuralPoints:
    """Run Algorithm 1 on ``frames`` (see the module docstring), with the pixel sizes of ``config`` fitted to the
    frame width (:meth:`SpeConfig.sized_for`; a ``tracker`` given here is used as it is). The tracks record
    ``config`` as given."""
    config.validate()
    given = config
    num_frames, width, height = len(frames), frames.width, frames.height
    config = config.sized_for(width)
    small = width < config.small_frame_width_px
    tracker = tracker if tracker is not None else make_tracker(config)
    tau, num = point_budget(config, width, height)
    # Unmasked frames (the motion-mask estimator's own SPE among them) keep a permutation of the candidate list: the
    # per-pixel order there cost mask IoU on fresh seeds (bench/RESULTS.md, issue 10, the static depth range).
    rng = np.random.default_rng(config.seed)
    moving = None
    if frames.masks is not None:
        moving = np.stack([dilate_mask(m, config.mask_dilation_px) for m in frames.masks])  # [N, H, W]

    frame_ids: list[list[np.ndarray]] = [[] for _ in range(num_frames)]  # per frame: id arrays of each batch
    frame_xy: list[list[np.ndarray]] = [[] for _ in range(num_frames)]  # per frame: [k, 2] arrays of each batch
    count = np.zeros(num_frames, dtype=np.int64)  # [N] points with credit per frame
    history = _Sightings(config.lk_window_px)
    greys = _GreyFrames(frames, config.reid_max_gap)
    num_points = 0
    no_candidates = []

    def add_tracks(i: int, ids: np.ndarray, tracks: np.ndarray, span: np.ndarray) -> None:
        """Credit points ``ids`` [k] from frame i for ``span`` [k] frames along ``tracks`` [L, k, 2]."""
        for t in range(int(span.max())):
            alive = span > t
            frame_ids[i + t].append(ids[alive])
            frame_xy[i + t].append(tracks[t, alive].astype(np.float32))
            count[i + t] += int(alive.sum())
        history.record(i, ids, tracks, span, greys[i] if config.reidentify else None)

    for i in progress_track(range(num_frames), description="Structural points", disable=not progress):
        if count[i] >= num or i == num_frames - 1:  # a point seeded on the last frame could be seen only once
            continue
        if config.reidentify and i > 0:
            ids, xy = _reidentify_lost(greys, i, frame_ids, frame_xy, history, config)
            ids, xy = ids[: min(num, tau - int(count[i]))], xy[: min(num, tau - int(count[i]))]
            if len(ids):
                tracks, visible = tracker.track(frames.rgb[i:], _queries(xy))
                span = credit_span(tracks, visible, None if moving is None else moving[i:], width, height)
                if (span > 0).any():
                    add_tracks(i, ids[span > 0], tracks[:, span > 0], span[span > 0])
            if count[i] >= num:
                continue
        need = min(num, tau - int(count[i]))
        mask_i = None if moving is None else moving[i]
        candidates = structural_candidates(frames.rgb[i], mask_i, config.canny_low, config.canny_high,
                                           config.maxfilter_window, config.border_px)
        existing = np.concatenate(frame_xy[i]) if frame_xy[i] else np.zeros((0, 2), np.float32)
        priority = rng if mask_i is None else pixel_priorities(config.seed, i, width, height)
        wanted = need * config.candidate_pool_factor
        pool = spaced_random_subset(candidates, existing, wanted, config.min_distance_px, priority)
        if len(pool) < wanted and config.canny_adaptive_quantile < 1:  # fill up with the frame's fainter edges
            low, high = contrast_thresholds(frames.rgb[i], config.canny_adaptive_quantile,
                                            config.canny_low / max(config.canny_high, 1e-9))
            if high < config.canny_high:
                faint = structural_candidates(frames.rgb[i], mask_i, min(low, config.canny_low), high,
                                              config.maxfilter_window, config.border_px)
                more = spaced_random_subset(faint, np.concatenate([existing, pool]), wanted - len(pool),
                                            config.min_distance_px, priority)
                pool = np.concatenate([pool, more])
        if len(pool) < wanted and small and config.corner_fill_quality > 0:  # then with the frame's corners
            corners = corner_candidates(frames.rgb[i], mask_i, config.corner_fill_quality, config.lk_window_px,
                                        config.border_px)
            more = spaced_random_subset(corners, np.concatenate([existing, pool]), wanted - len(pool),
                                        config.min_distance_px, priority)
            pool = np.concatenate([pool, more])
        if len(pool) == 0:
            if len(candidates) == 0:
                no_candidates.append(frames.names[i])
            continue
        step_tracks, step_visible = tracker.track(frames.rgb[i:i + 2], _queries(pool))
        step_moving = None if moving is None else moving[i:i + 2]
        survives = credit_span(step_tracks, step_visible, step_moving, width, height) >= 2
        seeds = pool[survives][:need]  # the strong edges' candidates first, each set in random order
        if len(seeds) == 0:
            continue
        tracks, visible = tracker.track(frames.rgb[i:], _queries(seeds))
        span = credit_span(tracks, visible, None if moving is None else moving[i:], width, height)  # [k]
        ids = num_points + np.arange(len(seeds), dtype=np.int32)
        num_points += len(seeds)
        add_tracks(i, ids, tracks, span)
    if no_candidates:
        shown = ", ".join(no_candidates[:10]) + (", ..." if len(no_candidates) > 10 else "")
        logger.warning("%d frame(s) have no structural candidates (texture-less or fully masked) and get no new "
                       "points: %s", len(no_candidates), shown)
    points = _pack(frame_ids, frame_xy, num_points, tau)
    empty = [frames.names[i] for i in np.nonzero((points[1] >= 0).sum(axis=1) == 0)[0]]
    if empty:
        logger.warning("%d frame(s) end up with no structural points: %s", len(empty),
                       ", ".join(empty[:10]) + (", ..." if len(empty) > 10 else ""))
    return StructuralPoints(points_2d=points[0], point_ids=points[1], num_points=points[2],
                            image_size=(width, height), frame_names=list(frames.names),
                            times=frames.times.astype(np.float32), config_json=given.to_json())


class _Sightings:
    """First sighting (frame, pixel, patch) and last sighting (frame, pixel) of every 3D id issued so far."""

    def __init__(self, window_px: int) -> None:
        self.window_px = window_px
        self.first_frame, self.last_frame = np.zeros(0, np.int64), np.zeros(0, np.int64)  # [H]
        self.first_xy, self.last_xy = np.zeros((0, 2)), np.zeros((0, 2))  # [H, 2]
        self.first_patch = np.zeros((0, window_px ** 2), np.float32)  # [H, S]

    def record(self, i: int, ids: np.ndarray, tracks: np.ndarray, span: np.ndarray,
               grey: Optional[np.ndarray]) -> None:
        """Points ``ids`` [k] credited from frame i (``grey`` [H, W] uint8, None: no patches) for ``span`` [k] >= 1
        frames along ``tracks`` [L, k, 2]."""
        grow = int(ids.max()) + 1 - len(self.last_frame)
        if grow > 0:
            self.first_frame = np.concatenate([self.first_frame, np.full(grow, -1)])
            self.last_frame = np.concatenate([self.last_frame, np.full(grow, -1)])
            self.first_xy = np.concatenate([self.first_xy, np.zeros((grow, 2))])
            self.last_xy = np.concatenate([self.last_xy, np.zeros((grow, 2))])
            self.first_patch = np.concatenate([self.first_patch, np.zeros((grow, self.window_px ** 2), np.float32)])
        new = self.first_frame[ids] < 0
        self.first_frame[ids[new]], self.first_xy[ids[new]] = i, tracks[0, new]
        if grey is not None and new.any():
            self.first_patch[ids[new]] = first_patches(grey, tracks[0, new].astype(np.float64), self.window_px)
        self.last_frame[ids] = i + span - 1
        self.last_xy[ids] = tracks[span - 1, np.arange(len(ids))]


class _GreyFrames:
    """Grey uint8 frames [H, W] on demand, keeping only the last ``keep`` + 2 frames asked for."""

    def __init__(self, frames: Frames, keep: int) -> None:
        self.frames, self.keep, self.cache = frames, keep, {}

    def __getitem__(self, i: int) -> np.ndarray:
        if i not in self.cache:
            self.cache[i] = cv2.cvtColor(self.frames.rgb[i], cv2.COLOR_RGB2GRAY)
            for old in [k for k in self.cache if k < i - self.keep - 1]:
                del self.cache[old]
        return self.cache[i]


def _reidentify_lost(greys: _GreyFrames, i: int, frame_ids: list[list[np.ndarray]], frame_xy: list[list[np.ndarray]],
                     history: _Sightings, config: SpeConfig) -> tuple[np.ndarray, np.ndarray]:
    """Ids [k] and pixels [k, 2] on frame i of the points lost in the last ``reid_max_gap`` frames that are found
    again there (:func:`sc4dgs_ns.spe.reidentify.reidentify`), kept ``min_distance_px`` from the points on frame i
    and from each other."""
    lost = np.flatnonzero((history.last_frame < i) & (history.last_frame >= i - config.reid_max_gap))
    if lost.size == 0 or not frame_ids[i]:
        return np.zeros(0, np.int32), np.zeros((0, 2))
    options = ReidOptions(min_shared=config.reid_min_shared, epipolar_px=config.reid_epipolar_px,
                          min_ncc=config.lk_min_ncc, window_px=config.lk_window_px,
                          pyramid_levels=config.lk_pyramid_levels, fb_threshold_px=config.fb_threshold_px)
    ids_now, xy_now = np.concatenate(frame_ids[i]), np.concatenate(frame_xy[i]).astype(np.float64)
    grey_now = greys[i]
    grads_now = grey_and_gradients(grey_now)

    def sightings(j: int, xy: np.ndarray) -> Sightings:
        ids_then = np.concatenate(frame_ids[j]) if frame_ids[j] else np.zeros(0, np.int32)
        xy_then = np.concatenate(frame_xy[j]) if frame_xy[j] else np.zeros((0, 2), np.float32)
        _, a, b = np.intersect1d(ids_then, ids_now, assume_unique=True, return_indices=True)
        return Sightings(greys[j], xy, xy_then[a].astype(np.float64), xy_now[b])

    found_ids, found_xy = [], []
    for j in np.unique(history.last_frame[lost]):
        group = lost[history.last_frame[lost] == j]
        xy, ok = reidentify(sightings(int(j), history.last_xy[group]), history.first_patch[group], grey_now,
                            options, grads_now)
        starts = history.first_frame[group]
        for f in np.unique(starts[ok & (starts != j)]):  # on the epipolar line of the first sighting too
            sel = ok & (starts == f)
            ok[sel] = on_epipolar_lines(sightings(int(f), history.first_xy[group[sel]]), xy[sel], options)
        found_ids.append(group[ok])
        found_xy.append(xy[ok])
    ids, xy = np.concatenate(found_ids).astype(np.int32), np.concatenate(found_xy)
    keep = []
    taken = [p for p in xy_now]
    for k in range(len(ids)):
        if all((xy[k] - q) @ (xy[k] - q) >= config.min_distance_px ** 2 for q in taken):
            keep.append(k)
            taken.append(xy[k])
    return ids[keep], xy[keep]


def _queries(xy: np.ndarray) -> np.ndarray:
    """Queries ``[K, 3]`` (t = 0, x, y) for points ``[K, 2]`` on the first frame of the clip given to the tracker."""
    return np.concatenate([np.zeros((len(xy), 1), np.float32), xy.astype(np.float32)], axis=1)


def _pack(frame_ids: list[list[np.ndarray]], frame_xy: list[list[np.ndarray]], num_points: int,
          tau: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Per-frame lists -> ``points_2d`` ``[N, tau, 2]``, ``point_ids`` ``[N, tau]``, H, without 3D points seen in
    fewer than two frames and with ids renumbered compactly (in order of first appearance)."""
    num_frames = len(frame_ids)
    ids_per_frame = [np.concatenate(f) if f else np.zeros(0, np.int32) for f in frame_ids]
    xy_per_frame = [np.concatenate(f) if f else np.zeros((0, 2), np.float32) for f in frame_xy]
    seen = np.bincount(np.concatenate(ids_per_frame), minlength=num_points) if num_points else np.zeros(0, int)
    keep = seen >= 2  # [H_old]
    new_id = np.cumsum(keep) - 1  # [H_old]
    points_2d = np.full((num_frames, tau, 2), -1.0, dtype=np.float32)
    point_ids = np.full((num_frames, tau), -1, dtype=np.int32)
    for f in range(num_frames):
        kept = keep[ids_per_frame[f]]
        k = int(kept.sum())
        point_ids[f, :k] = new_id[ids_per_frame[f][kept]]
        points_2d[f, :k] = xy_per_frame[f][kept]
    return points_2d, point_ids, int(keep.sum())


def run_spe(data: Path, output_dir: Optional[Path], config: SpeConfig, progress: bool = True,
            video: Optional[VideoOptions] = None) -> Path:
    """Load ``data`` (a video decoded as ``video`` says), extract structural points, write ``<output>/tracks.npz``
    and the pictures ``tracks.png`` / ``tracks.mp4`` (default output ``<scene>/sc4dgs/``). Returns the path of
    ``tracks.npz``."""
    from sc4dgs_ns.spe.visualise import write_track_pictures

    config.validate()
    output_dir = Path(output_dir) if output_dir is not None else default_output_dir(Path(data))
    frames = load_frames(Path(data), cache_dir=output_dir, video=video, progress=progress)
    points = extract_structural_points(frames, config, progress=progress)
    path = points.save(output_dir / TRACKS_FILE)
    write_track_pictures(frames, points, output_dir)
    if progress:
        counts = points.counts()
        Console().print(f"[bold]SPE[/bold]: {points.num_points} 3D points, {counts.min()}-{counts.max()} "
                        f"(mean {counts.mean():.1f}) per frame over {len(points)} frames -> {path}")
    return path
