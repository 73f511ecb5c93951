"""Configuration of structural points extraction (SPE); saved into ``tracks.npz`` as ``config_json``."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

from sc4dgs_ns.errors import InputError

TRACKS_FILE = "tracks.npz"
"""The structural points of a scene, in its output folder (:meth:`sc4dgs_ns.spe.extract.StructuralPoints.save`)."""
SPE_OUTPUTS = (TRACKS_FILE, "tracks.png", "tracks.mp4")
"""Everything SPE writes into the output folder (the pictures: :func:`sc4dgs_ns.spe.visualise.write_track_pictures`)."""


def spe_option(name: str) -> str:
    """The command-line flags of the :class:`SpeConfig` field ``name`` in each tool that takes it."""
    flag = name.replace("_", "-")
    return (f"--{flag} (sc4dgs-spe) / --config.spe.{flag} (sc4dgs-calibrate) / "
            f"sc4dgs-data --calibration.spe.{flag} (ns-train)")


@dataclass
class SpeConfig:
    """Structural points extraction (the paper's Algorithm 1)."""

    points_per_frame: int = 100
    """tau: the most structural points a frame holds."""
    reseed_threshold: int = 90
    """num: when fewer than this many points survive on a frame, num new ones are seeded there (capped so that the
    frame holds at most tau). With num close to tau every frame keeps about tau points."""
    points_per_megapixel: float = 1000.0
    """Frames larger than points_per_frame / this megapixels hold proportionally more points: tau and num grow to
    this many per megapixel (640x480: 307 and 276; 960x540: 518 and 467), as larger images resolve more structure
    (0: tau and num fixed)."""
    small_frame_width_px: int = 192
    """Frames narrower than this get the pixel sizes below (maxfilter_window, mask_dilation_px, border_px,
    min_distance_px, lk_window_px) shrunk by width / this, to half at most (96 px: 5, 3, 4, 4, 11): sized for larger
    frames they leave a 96 px frame 10-30 points, 3-frame tracks on a 12-frame rig and a focal off by 13 % (0: off)."""
    maxfilter_window: int = 7
    """W: a candidate is the maximum of the summed RGB gradient magnitude in its W x W window (pixels, odd)."""
    canny_low: float = 50.0
    """Canny hysteresis low threshold (grey levels 0..255)."""
    canny_high: float = 150.0
    """Canny hysteresis high threshold (grey levels 0..255)."""
    canny_adaptive_quantile: float = 0.8
    """A frame whose Canny edges give fewer candidates than a full pool (low contrast, blur) fills the pool with the
    candidates of thresholds relative to its own contrast where they are lower: the high one at this quantile of
    its gradient magnitude, the low one in the canny_low / canny_high ratio (1: off)."""
    corner_fill_quality: float = 0.05
    """A frame narrower than small_frame_width_px whose edge candidates (both Canny thresholds) do not fill the pool
    fills it with Shi-Tomasi corners whose smaller structure-tensor eigenvalue (over the Lucas-Kanade window) is
    above this fraction of the frame's largest (0: off): the shrunk window finds too little structure on blurred tiny
    frames (a 96 px facade: 56 of 62 frames below 8 points without, 25 points a frame with). Larger frames
    never use them (at 320 px they moved an orbit's focal error from 0.04 to 0.12 %)."""
    mask_dilation_px: int = 5
    """The motion mask is grown by this radius (pixels) before removing candidates and checking credits."""
    border_px: int = 8
    """Candidates closer than this to the image border are dropped (pixels)."""
    min_distance_px: float = 8.0
    """New points keep at least this distance to each other and to the points already on the frame (pixels)."""
    candidate_pool_factor: int = 4
    """New points are drawn from a random pool of this many times the number needed; pool points that do not survive
    into the next frame are skipped (so every new point is seen at least twice)."""
    fb_threshold_px: float = 1.0
    """Lucas-Kanade: a point is dropped when tracking it forward then backward misses by more than this (pixels)."""
    lk_window_px: int = 21
    """Lucas-Kanade window size (pixels, odd)."""
    lk_pyramid_levels: int = 3
    """Lucas-Kanade pyramid levels above the full resolution."""
    lk_min_corner_ratio: float = 0.15
    """Lucas-Kanade: a point whose patch has a structure-tensor eigenvalue ratio (small / large) below this is not
    trackable (a plain edge slides along itself) and is never picked."""
    lk_min_ncc: float = 0.95
    """Lucas-Kanade: a point is dropped when its patch matches the first observation with a normalised
    cross-correlation below this (occlusion, appearance change)."""
    lk_guided_below: float = 0.5
    """Lucas-Kanade: when a frame step keeps fewer than this fraction of its points (a displacement beyond the
    pyramid's reach: wide baselines, fast pans), all are tracked again from the prediction of the homography of
    SIFT matches between the two frames (0: off)."""
    tracker: Literal["lucas-kanade", "cotracker-onnx"] = "lucas-kanade"
    """Point tracker: pyramidal Lucas-Kanade (CPU, offline) or CoTracker exported to ONNX
    (docs/cotracker_onnx.md)."""
    onnx_model: Optional[Path] = None
    """CoTracker ONNX file (needed for tracker=cotracker-onnx)."""
    onnx_window: Optional[int] = None
    """CoTracker window length in frames; default the model's fixed time length, else the whole video at once."""
    onnx_overlap: int = 4
    """Frames shared by consecutive CoTracker windows (the chained points are re-queried inside the overlap)."""
    reidentify: bool = True
    """Before new 3D ids are issued on a frame, look again for the points lost in the last reid_max_gap frames
    (homography prediction, Lucas-Kanade, a fit of the first sighting's patch that must match as well as
    lk_min_ncc, epipolar checks; sc4dgs_ns/spe/reidentify.py), so that a point that reappears keeps its id and its
    track gets longer."""
    reid_max_gap: int = 30
    """Re-identification looks for points lost at most this many frames ago."""
    reid_epipolar_px: float = 1.0
    """A re-identified point lies within this distance of its epipolar line(s) (pixels)."""
    reid_min_shared: int = 20
    """Re-identification needs this many points tracked through both frames (for the homography and the
    fundamental matrix)."""
    seed: int = 0
    """Random seed for picking new points."""

    def validate(self) -> None:
        """Raise :class:`InputError` naming the option when a value cannot work."""
        checks = [
            (self.points_per_frame >= 1, "points_per_frame", "must be >= 1"),
            (1 <= self.reseed_threshold <= self.points_per_frame, "reseed_threshold",
             f"must be in [1, points_per_frame={self.points_per_frame}]"),
            (self.maxfilter_window >= 1 and self.maxfilter_window % 2 == 1, "maxfilter_window", "must be odd and >= 1"),
            (0 <= self.canny_low <= self.canny_high, "canny_low", "must be in [0, canny_high]"),
            (0 < self.canny_adaptive_quantile <= 1, "canny_adaptive_quantile", "must be in (0, 1]"),
            (self.points_per_megapixel >= 0, "points_per_megapixel", "must be >= 0"),
            (self.small_frame_width_px >= 0, "small_frame_width_px", "must be >= 0"),
            (0 <= self.corner_fill_quality < 1, "corner_fill_quality", "must be in [0, 1)"),
            (self.mask_dilation_px >= 0, "mask_dilation_px", "must be >= 0"),
            (self.border_px >= 0, "border_px", "must be >= 0"),
            (self.min_distance_px >= 0, "min_distance_px", "must be >= 0"),
            (self.candidate_pool_factor >= 1, "candidate_pool_factor", "must be >= 1"),
            (self.fb_threshold_px > 0, "fb_threshold_px", "must be > 0"),
            (self.lk_window_px >= 3 and self.lk_window_px % 2 == 1, "lk_window_px", "must be odd and >= 3"),
            (self.lk_pyramid_levels >= 0, "lk_pyramid_levels", "must be >= 0"),
            (0 <= self.lk_min_corner_ratio <= 1, "lk_min_corner_ratio", "must be in [0, 1]"),
            (-1 <= self.lk_min_ncc <= 1, "lk_min_ncc", "must be in [-1, 1]"),
            (0 <= self.lk_guided_below <= 1, "lk_guided_below", "must be in [0, 1]"),
            (self.onnx_overlap >= 1, "onnx_overlap", "must be >= 1"),
            (self.reid_max_gap >= 1, "reid_max_gap", "must be >= 1"),
            (self.reid_epipolar_px > 0, "reid_epipolar_px", "must be > 0"),
            (self.reid_min_shared >= 8, "reid_min_shared", "must be >= 8 (a fundamental matrix needs 8 points)"),
            (self.tracker != "cotracker-onnx" or self.onnx_model is not None, "onnx_model",
             "needed with tracker=cotracker-onnx; give the exported CoTracker .onnx file"),
            (self.onnx_model is None or Path(self.onnx_model).is_file(), "onnx_model",
             "file not found; give the CoTracker .onnx file exported as in docs/cotracker_onnx.md"),
        ]
        for ok, name, message in checks:
            if not ok:
                raise InputError(f"{spe_option(name)}: {message}")

    def sized_for(self, width: int) -> "SpeConfig":
        """The settings for frames ``width`` pixels wide: below ``small_frame_width_px`` the pixel sizes shrink by
        width / small_frame_width_px (at least 0.5), windows staying odd."""
        if not self.small_frame_width_px or width >= self.small_frame_width_px:
            return self
        scale = max(0.5, width / self.small_frame_width_px)

        def pixels(size: int) -> int:
            return int(size * scale + 0.5)

        return dataclasses.replace(
            self, maxfilter_window=max(1, pixels(self.maxfilter_window) | 1),
            lk_window_px=max(3, pixels(self.lk_window_px) | 1), mask_dilation_px=pixels(self.mask_dilation_px),
            border_px=pixels(self.border_px), min_distance_px=self.min_distance_px * scale)

    def to_json(self) -> str:
        return json.dumps({k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(self).items()})

    @classmethod
    def from_json(cls, text: str) -> "SpeConfig":
        data = json.loads(text)
        known = {f.name for f in dataclasses.fields(cls)}
        config = cls(**{k: v for k, v in data.items() if k in known})
        if config.onnx_model is not None:
            config.onnx_model = Path(config.onnx_model)
        return config
