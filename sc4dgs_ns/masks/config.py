"""Settings of the motion-mask estimator (a plain dataclass that imports no solver: it is part of
``CalibrationConfig``, whose fields are the CLI's ``--config.masks-estimator.*``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sc4dgs_ns.errors import InputError

MASKS_DIR = "masks"
"""Folder of the masks a calibration used, in its output folder (``<output>/masks/<frame name>.png``)."""
MASKS_SHEET = "masks.png"
"""Contact sheet of the frames with their masks tinted, in the output folder."""
MASK_MODES = ("auto", "given", "none")


@dataclass
class MaskEstimatorConfig:
    """Automatic motion masks: flag the structural-point tracks that move independently of the camera, then
    densify them to pixel masks with optical flow checked against the calibrated cameras."""

    epipolar_gap_frames: int = 3
    """Frame gap of the pairs whose fundamental matrix / homography (MAGSAC) screens the tracks first."""
    epipolar_sigmas: float = 5.0
    """A track whose median epipolar (or homography) residual exceeds this many robust noise sigmas is moving."""
    epipolar_min_px: float = 2.0
    """Floor of the two-view threshold (pixels): only the clear cases are flagged before calibrating (two views
    cannot see a motion along the epipolar lines, and a homography leaves a little parallax unexplained)."""
    calibration_rounds: int = 2
    """Calibrate on the confident-static tracks, flag the tracks the cameras do not explain, repeat this often."""
    confident_quantile: float = 0.5
    """The first calibration is checked against one on the tracks whose two-view residual is at most this
    quantile (the confident-static tracks; 0: no check)..."""
    confident_error_ratio: float = 2.0
    """... and replaced by it where it explains those tracks this many times worse (median reprojection error):
    the less confident tracks then bend the cameras, as a moving object does before a plane, whose homography
    leaves the two-view screening nothing to flag (measured: 0.89-1.38 on scenes the first calibration gets right,
    4.8 and 6.4 where it does not)."""
    round_error_ratio: float = 1.5
    """A later calibration round (after the flagged tracks are dropped) is kept only where it explains the tracks
    both it and the round before used at most this many times worse (median reprojection error); otherwise the
    round before and its flags stand. Dropping movers should fit the rest no worse; a round that does has fallen
    into another basin (v48 room-cross: focal 282.4 px, ground truth 285, then 196.3 at a ratio of 1.76, and 43 %
    of each frame masked instead of 14 %)."""
    intermediate_extra_starts: int = 6
    """Where the translating starts tried until two agree fit poorly (--config.solver.extra-starts-below-share), the
    intermediate calibrations try up to this many more (every focal not yet tried: the rotation model's, the
    homography's, --config.solver.focal-factors x width; --config.solver.extra-translating-starts; 0: none, as the
    final calibration). A mover's tracks can leave two wrong starts agreeing (s43 facade: 99.8 px, ground truth
    244.8; 243.2 with the extra starts)."""
    intermediate_share_margin: float = 0.05
    """The intermediate calibrations' --config.solver.extra-start-share-margin."""
    residual_sigmas: float = 5.0
    """A track whose RMS reprojection error (best of a triangulated and a far point) exceeds this many robust
    sigmas of the static tracks' errors is moving."""
    min_residual_px: float = 0.5
    """Floor of the reprojection threshold (pixels)."""
    max_misfit_fraction: float = 0.05
    """The dense stage neither judges nor compares with a frame where more than this share of the intermediate
    calibration's static sightings miss their points' images by 3x the flagging threshold (1: never): its pose is
    off, and whole static objects would show as moving there. Its masks come from its neighbours along the flow.
    (s41 distant: 11 % on the one frame whose pose was wrong; at most 3.1 % on any frame of 96 other scenes, DAVIS
    included.)"""
    flow_gap_frames: int = 2
    """Dense stage: optical flow (OpenCV DIS) from each frame to the frames this far before and after it."""
    carry_gap_frames: int = 1
    """Masks are carried from frame to frame (seeding, holding, temporal vote) along the flow over this gap: 1
    links every frame with its neighbours (with the flow gap of 2 alone, the even and the odd frames would form
    two chains that never exchange a mask)."""
    rotation_compensated: bool = True
    """Warp each frame onto the other by the calibrated camera rotation before the flow (the flow then only finds
    the parallax and what moves)."""
    gain_tolerance: float = 0.03
    """Where frame i is more than this fraction brighter or darker than the frame it is compared with (the median
    ratio of corresponding pixels under a first flow), the other frame is scaled by that ratio and the flow computed
    again, and the appearance checks use it too (0: off): a lighting or exposure change otherwise shows as flow
    errors on smooth surfaces. Smaller differences are left alone: the ratio itself is that noisy."""
    flow_gap_levels: int = 3
    """Also compare each frame with the frames 2, 4, ... x flow_gap_frames away (this many gaps in all: slow
    objects show over longer gaps) and keep the largest residual, each in units of its own threshold and capped by
    gap_growth_cap."""
    gap_growth_cap: float = 2.5
    """A pixel's residual at a doubled gap counts only up to this many times its residual at the gap before (in
    threshold units): a moving object's residual grows about linearly with the gap, while the flow's failures at
    long gaps (large disocclusions before a near object) appear at one gap alone."""
    flow_sigmas: float = 4.0
    """A pixel is moving where its flow misses the calibrated cameras' prediction (any depth in front of the
    camera, up to max_inverse_depth_factor x the nearest static point) by this many robust sigmas."""
    depth_consistency_weight: float = 2.0
    """Where both compared frames' flows are reliable, the residual is at least this many times how far the two
    flows are from one static depth (:func:`sc4dgs_ns.masks.dense.depth_consistency_px`; the distance includes each
    flow's miss of its own static segment): an object moving along the epipolar lines fits each pair by a wrong
    depth, but not both by the same one (0: off)..."""
    consistency_match_ratio: float = 2.0
    """... where no one static depth matches both frames' appearance (mean absolute grey difference over
    static_match_window_px) within this many times the two flows' match: a flow dragged at an occlusion edge also
    misses one depth, but there the true depth matches both frames about as well as the flows do..."""
    depth_consistency_levels: int = 1
    """... at the first this many of the flow_gap_levels gaps (0: off). On the 48 tuning scenes of seeds 0-7, 1
    (the 2-frame gap) raised the mean mask IoU from 0.931 to 0.940 and lowered none by more than 0.02; 3 gained
    more on seed 5 but marked a near static box as moving on s0 distant (0.894 -> 0.432): over 8 frames the two
    pairs' refitted poses and the flows at the near surfaces no longer agree on one depth (bench/RESULTS.md
    issue 10)."""
    min_flow_residual_px: float = 1.0
    """Floor of the dense threshold (pixels)."""
    weak_fraction: float = 0.6
    """Moving regions grow into the connected pixels above this fraction of the threshold (hysteresis)..."""
    grow_fraction: float = 0.03
    """... at most this fraction of the image diagonal away."""
    flow_fb_threshold_px: float = 1.0
    """Flow forward-backward mismatch above which a pixel is occluded (no vote)."""
    flow_finest_scale: int = 0
    """Last pyramid level of the dense flow (OpenCV DIS): 0 computes it at full resolution; 1 (the medium preset's)
    at half resolution, upsampled, in about half the flow time (the dense stage takes 1.47x as long at 0 on DAVIS),
    and drags the flow of thin near structures towards the background (a pole in the distant layout: 0.46-0.58 px
    off at 1, 0.13-0.16 at 0). Mean mask IoU at 0 against 1: tuning panel 0.961 vs 0.940, varied seeds 41-46 0.737
    vs 0.679 (RESULTS, issue 10; measured on frames not enlarged: flow_min_long_side_px 0). On enlarged frames the
    levels are of the enlarged ones."""
    flow_min_long_side_px: int = 480
    """Frames whose long side is under this (pixels) are enlarged by the smallest integer factor that reaches it
    before the flow, which is averaged back (0: never): OpenCV DIS matches 8-pixel patches, so in a small frame a
    thin near structure or a small object shares its patches with the background. Against 0, on the 36 varied
    scenes of seeds 41-46 (96-320 px): mean mask IoU 0.835 -> 0.881, 31 -> 33 at 0.7 (s44 distant 320 px, its near
    pole: 0.485 -> 0.961; s45 distant 160 px: 0.356 -> 0.821), calibrations within 1.5x of the given-mask ones 32
    -> 35 (strict); the 48 tuning scenes (240 px): 0.958 -> 0.967; the whole calibration about 2x as long at these
    sizes; frames of 480 px and more are unchanged (bench/RESULTS.md issue 10)."""
    flow_memory_gb: float = 2.0
    """Memory kept for the flows between frame pairs (about 8 a frame, 4.7 MB each at 960x540): beyond it the least
    recently used are dropped and computed again when needed (slower, the same masks)."""
    refit_translation: bool = True
    """Refit each compared pair's translation direction to its dense flow (the calibrated rotation and translation
    length kept) before testing the pixels against it: a far background leaves the sparse calibration's translation
    direction weakly determined (10-20 degrees off on the distant layout)."""
    refit_exclusion_passes: int = 1
    """Compute the masks again this many times (0: off; none without refit_translation), each pass refitting those
    translation directions without the pixels of the previous pass's final masks, grown by grow_fraction (the flows
    are reused as far as flow_memory_gb holds them, and the frames with nothing to leave out keep the previous
    pass's residuals: their refits would be the same). A large mover before a far background pulls the refit towards
    its own motion, and the near static structure is then marked moving (s46 distant: the refit 22-48 degrees off
    on the frames where the ball is large, 2-5 degrees without its pixels; mask IoU 0.491 -> 0.885, bench/RESULTS.md
    issue 10). It helps only where the first pass caught part of the mover: one that marked the static structure
    and missed the mover leaves the static pixels out, and the next pass fits the mover again."""
    static_region_fraction: float = 0.25
    """A candidate region is dropped where, in more than this fraction of its tested pixels and compared frames,
    a static point at some allowed depth matches the other frame's appearance (mean absolute grey difference over
    static_match_window_px) better than static_match_ratio x the flow's own match: the flow there is wrong (dragged
    at an occlusion edge, lost on a thin near pillar before a far background), nothing moves. Decided per region:
    on a slow, smoothly textured object a static depth matches some pixels as well as the flow does (0: off)."""
    static_match_ratio: float = 0.5
    """A static depth explains a pixel better than its flow where its appearance difference is below this
    fraction of the flow's."""
    static_match_window_px: int = 5
    """Window of that appearance match (pixels, odd)."""
    max_inverse_depth_factor: float = 1.5
    """Nearest allowed static depth = nearest static point depth (0.5th percentile) / this factor (not under a
    rotation-dominant calibration: rotation_parallax_factor)."""
    range_track_error_factor: float = 3.0
    """The static points that set that range include the tracks flagged as moving whose point triangulated with the
    calibrated cameras lies in front of every view that sees it with an RMS reprojection error of at most this many
    times the flagging threshold (residual_sigmas, min_residual_px) and that are seen at least range_track_min_views
    times: such a track is consistent with a static point at that depth (a near structure with few tracks before
    a far background: its tracks miss the far points' tight threshold by a fraction of a pixel), while a moving
    object's track seldom triangulates that well (0: the unflagged static points alone). Not under a
    rotation-dominant calibration (rotation_parallax_factor)."""
    rotation_parallax_factor: float = 3.0
    """Under a rotation-dominant calibration (whose points do not measure depth) the largest allowed static inverse
    depth is instead this many times the 99.5th percentile of the inverse depths that the static tracks seen at
    least range_track_min_views times show by their parallax (camera units of that calibration). On 25 rotate
    scenes 3 and 6 give the same mean mask IoU; 1.5 marks near static structure as moving (bench/RESULTS.md
    issue 10)."""
    range_track_min_views: int = 8
    """Fewest sightings of such a track: a short track of a moving object fits some static point about as well as
    a static one does (on 13 tuning scenes of seeds 0-7, 3 views admitted 79 flagged tracks, 28 of them on the moving
    object; 8 views admitted 16, 2 of them on the object, and kept the near structure of s7 distant). Also the
    fewest sightings of a static track whose parallax counts under a rotation-dominant calibration."""
    min_area_fraction: float = 0.002
    """Moving regions without a seed are kept only above this share of the frame, and then where they persist (below)
    or have a median residual of 3x the threshold."""
    track_seeds: bool = True
    """Also keep the regions above the threshold that hold a track flagged as moving (on the frame or at most
    flow_gap_frames away): a slow or small object that neither persists nor stands out strongly is kept where the
    tracks say it moves (varied seeds 41-46: mean IoU 0.798 -> 0.835, 29 -> 31 of 36 at 0.7; s42 box_room 0.000 ->
    0.928, s44 box_room 0.463 -> 0.728; DAVIS bmx-trees as an mp4 0.229 -> 0.206). Ignored (off) under a
    rotation-dominant calibration of the mask stage, whose flagged tracks include near static structure by its
    parallax (DAVIS bmx-trees: false regions in the foliage, IoU 0.334 -> 0.275, and the calibration turned from a
    rotation to a translation). It was off while the masks had no hold and no quiet-pixel snapping, when flagged
    tracks at a near pillar's occlusion edges seeded false regions there (bench/RESULTS.md, issue 10)."""
    persistence_min_median: float = 1.2
    """Regions are kept where they persist: regions of at least min_area_fraction with a median residual of this
    many thresholds..."""
    persistence_fraction: float = 0.66
    """... that the flow carries onto such a region in this fraction of the frames 1, 2, 4, ... gaps before and
    after (0: off; at the longest gap the flow often loses a small object, so not all of them)."""
    hold_frames: int = 24
    """Carry the regions confirmed by persistence along the flow into the following and preceding frames where they
    are not found, for at most this many frames (0: off): an object that slows down, turns or moves along the
    epipolar lines (where a static point at another depth explains it) stops showing against the background for a
    while. 24 instead of 12 kept the sphere of s32 orbit distant over its last 10 frames (IoU 0.634 -> 0.971),
    raised s6 orbit and distant of the 48 tuning scenes a little and changed none of 66 other fresh scenes
    (bench/RESULTS.md issue 10)."""
    hold_track_backing: bool = True
    """A carried region that holds a sighting of a track flagged as moving, and no pixel of the mask found on that
    frame, is held as long as such sightings last (the hold_frames count restarts there): a track's flag comes
    from all its frames, so it still marks the object where the object moves too slowly for the flow to show it."""
    hold_weak_fraction: float = 0.3
    """A carried region whose median residual is at least this fraction of the threshold, and hold_weak_contrast x
    that of its surround, is held as if found (the hold_frames count restarts there; 0: off): an object that moves
    too slowly for the threshold still stands out of the static background (s12-orbit room: median 0.4-0.8 on the
    object over its last 13 frames, 0.07-0.2 around it)..."""
    hold_weak_contrast: float = 4.0
    """... while a flow error at an occlusion edge raises its surround too (s1-orbit distant: a held false region at
    a near pillar, median 0.2-0.5, 1.3-3 x its surround)."""
    temporal_window: int = 1
    """Temporal smoothing: majority vote with the masks of the frames carry_gap_frames before and after, warped
    by the flow."""
    boundary_band_fraction: float = 0.04
    """Snap the masks to the colour edges (OpenCV GrabCut) within a band of this fraction of the image diagonal
    around their outline (0: off): the flow blurs an object's outline by a few pixels."""
    calibration_band_fraction: float = 0.02
    """The same snapping band (GrabCut and the hold's snapping; 0: off) for the estimated masks the calibration uses
    (SPE candidates, the solver's points); the masks written to <output>/masks/ (training, the copy to correct) use
    boundary_band_fraction. Given masks are used as they are. The wider band lets GrabCut
    take in a static box right behind a moving object, which costs the calibration static points; the narrower one
    fills an object's outline less. On the 36 varied scenes of seeds 41-46 the calibrations within 1.5x of the
    given-mask ones went from 25 to 30 (strict) and from 35 to 36 (the test rule), the written masks unchanged; 0.02
    for the written masks too cost their IoU (tuning mean 0.9629 -> 0.9358, bench/RESULTS.md issue 10)."""
    snap_static_fraction: float = 0.3
    """For the masks written to <output>/masks/, GrabCut leaves out as surely static the pixels more than 2 px outside
    a found mask (4 px with flow_finest_scale 1) whose background residual stays under this fraction of its
    threshold in every comparison (both directions, every gap, and the depth consistency; a comparison where the
    pixel's flow is unreliable does not count; 0: off). Judging by colour, GrabCut can take in a static region of
    the mover's colour that touches it (brick cells beside a sphere); the flow says where it may not reach. Not in
    the hold's snapping (an object is held where it barely moves, so its own pixels would count as static), nor for
    the masks the calibration uses and the second pass's refits leave out: smaller masks there let points near a
    mover's outline in (on DAVIS the calibration turned from a rotation at 966.3 px to a translation at 944.4 px,
    given masks 978.4 px, at the earlier 100-sigma parallax floor). On the 36 varied scenes of seeds 41-46 the mean
    IoU went from 0.7713 to 0.7984 (27 -> 29 at 0.7 or more), on the 48 tuning scenes from 0.9629 to 0.9569 (48
    still; bench/RESULTS.md issue 10)."""
    dilation_px: int = 0
    """Grow the final masks by this radius (pixels)."""

    def validate(self, prefix: str = "--config.masks-estimator.") -> None:
        """Raise :class:`InputError` naming the first setting that cannot work."""
        positive = ("epipolar_sigmas", "epipolar_min_px", "residual_sigmas", "min_residual_px", "flow_sigmas",
                    "min_flow_residual_px", "flow_fb_threshold_px", "flow_memory_gb")
        checks = [
            (self.epipolar_gap_frames >= 1, "epipolar_gap_frames", "must be >= 1"),
            (self.calibration_rounds >= 1, "calibration_rounds", "must be >= 1"),
            (0 <= self.flow_finest_scale <= 4, "flow_finest_scale", "must be in 0-4 (0: full resolution; 1: half)"),
            (_finite(self.confident_quantile) and 0 <= self.confident_quantile < 1, "confident_quantile",
             "must be in [0, 1) (0: off)"),
            (_finite(self.confident_error_ratio) and self.confident_error_ratio >= 1, "confident_error_ratio",
             "must be >= 1"),
            (self.round_error_ratio >= 1, "round_error_ratio", "must be >= 1 (inf: keep every round)"),
            (self.intermediate_extra_starts >= 0, "intermediate_extra_starts", "must be >= 0 (0: none)"),
            (_finite(self.intermediate_share_margin) and 0 <= self.intermediate_share_margin <= 1,
             "intermediate_share_margin", "must be in [0, 1]"),
            (_finite(self.max_misfit_fraction) and 0 < self.max_misfit_fraction <= 1, "max_misfit_fraction",
             "must be in (0, 1] (1: off)"),
            (self.flow_gap_frames >= 1, "flow_gap_frames", "must be >= 1"),
            (0 <= self.flow_min_long_side_px <= 8192, "flow_min_long_side_px", "must be in 0-8192 (0: off)"),
            (self.refit_exclusion_passes >= 0, "refit_exclusion_passes", "must be >= 0 (0: off)"),
            (self.carry_gap_frames >= 1, "carry_gap_frames", "must be >= 1"),
            (self.flow_gap_levels >= 1, "flow_gap_levels", "must be >= 1"),
            (_finite(self.gain_tolerance) and 0 <= self.gain_tolerance < 1, "gain_tolerance",
             "must be in [0, 1) (0: off)"),
            (_finite(self.depth_consistency_weight) and self.depth_consistency_weight >= 0, "depth_consistency_weight",
             "must be >= 0 (0: off)"),
            (_finite(self.consistency_match_ratio) and self.consistency_match_ratio > 0, "consistency_match_ratio",
             "must be > 0"),
            (self.depth_consistency_levels >= 0, "depth_consistency_levels", "must be >= 0 (0: off)"),
            *[(_finite(getattr(self, n)) and getattr(self, n) > 0, n, "must be > 0") for n in positive],
            (_finite(self.gap_growth_cap) and self.gap_growth_cap >= 1, "gap_growth_cap", "must be >= 1"),
            (_finite(self.max_inverse_depth_factor) and self.max_inverse_depth_factor >= 1,
             "max_inverse_depth_factor", "must be >= 1"),
            (_finite(self.range_track_error_factor) and self.range_track_error_factor >= 0,
             "range_track_error_factor", "must be >= 0 (0: off)"),
            (self.range_track_min_views >= 2, "range_track_min_views", "must be >= 2"),
            (_finite(self.rotation_parallax_factor) and self.rotation_parallax_factor >= 1,
             "rotation_parallax_factor", "must be >= 1"),
            (_finite(self.min_area_fraction) and 0 <= self.min_area_fraction <= 1, "min_area_fraction",
             "must be in [0, 1]"),
            (_finite(self.weak_fraction) and 0 < self.weak_fraction <= 1, "weak_fraction", "must be in (0, 1]"),
            (_finite(self.grow_fraction) and 0 <= self.grow_fraction <= 1, "grow_fraction", "must be in [0, 1]"),
            (_finite(self.persistence_min_median) and self.persistence_min_median >= 1, "persistence_min_median",
             "must be >= 1"),
            (_finite(self.persistence_fraction) and 0 <= self.persistence_fraction <= 1, "persistence_fraction",
             "must be in [0, 1]"),
            (self.hold_frames >= 0, "hold_frames", "must be >= 0"),
            (_finite(self.hold_weak_fraction) and 0 <= self.hold_weak_fraction <= 1, "hold_weak_fraction",
             "must be in [0, 1] (0: off)"),
            (_finite(self.hold_weak_contrast) and self.hold_weak_contrast >= 1, "hold_weak_contrast", "must be >= 1"),
            (self.temporal_window in (0, 1), "temporal_window", "must be 0 (off) or 1"),
            (_finite(self.boundary_band_fraction) and 0 <= self.boundary_band_fraction <= 0.2,
             "boundary_band_fraction", "must be in [0, 0.2]"),
            (_finite(self.calibration_band_fraction) and 0 <= self.calibration_band_fraction <= 0.2,
             "calibration_band_fraction", "must be in [0, 0.2]"),
            (_finite(self.snap_static_fraction) and 0 <= self.snap_static_fraction <= 1, "snap_static_fraction",
             "must be in [0, 1]"),
            (self.dilation_px >= 0, "dilation_px", "must be >= 0"),
            (_finite(self.static_region_fraction) and 0 <= self.static_region_fraction < 1,
             "static_region_fraction", "must be in [0, 1) (0: off)"),
            (_finite(self.static_match_ratio) and 0 < self.static_match_ratio <= 1, "static_match_ratio",
             "must be in (0, 1]"),
            (self.static_match_window_px >= 1 and self.static_match_window_px % 2 == 1, "static_match_window_px",
             "must be an odd number >= 1"),
        ]
        for ok, name, requirement in checks:
            if not ok:
                raise InputError(f"{prefix}{name.replace('_', '-')} {getattr(self, name)!r}: {requirement}")


def _finite(value: float) -> bool:
    return isinstance(value, (int, float)) and math.isfinite(value)
