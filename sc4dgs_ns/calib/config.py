"""Calibration settings and output file names: plain dataclasses that import no solver, so that nerfstudio's
dataparser discovery (which imports ``sc4dgs_ns.ns.dataparser``) and ``--help`` stay light. Docstrings under the
fields become the CLI help (``--config.solver.*``, ``--config.paper.*``, ``--config.spe.*``)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.masks.config import MASK_MODES, MaskEstimatorConfig
from sc4dgs_ns.spe.config import TRACKS_FILE, SpeConfig  # noqa: F401  (re-exported)

CALIBRATION_FILE = "calibration.json"
TRANSFORMS_FILE = "transforms.json"
COLMAP_DIR = "sparse/0"
PLY_FILE = "structural_points.ply"
POINTS_FILE = "structural_points.npz"
TRAJECTORY_FILE = "trajectory.png"
CACHE_VERSION = 6
"""Part of the cache key: raised when the same inputs and settings give other results (6: a near tie between two fits
of one camera model goes to one with a clearly larger inlier share; the motion masks' first calibration is checked
against the confident-static tracks; 5: the motion masks' static depth range counts the flagged tracks that
triangulate consistently; 4: a near tie between camera models goes to the simpler one; 3: SPE draws masked frames
in a mask-independent order; GrabCut starts from a reset RNG; a held mask region is judged by its reliable surround
only)."""
LOSSES = ("huber", "cauchy", "l2")


def check_settings(prefix: str, checks: list[tuple[bool, str, str]], values: object) -> None:
    """Raise :class:`InputError` for the first failed ``(ok, field, requirement)`` check, naming the option as the
    command line spells it (``prefix`` + field with hyphens) and the value given."""
    for ok, name, requirement in checks:
        if not ok:
            value = getattr(values, name)
            raise InputError(f"{prefix}{name.replace('_', '-')} {value!r}: {requirement}")


def _finite(*values: float) -> bool:
    return all(isinstance(v, (int, float)) and math.isfinite(v) for v in values)


@dataclass
class IncrementalOptions:
    """Settings of the incremental initialisation."""

    min_common: int = 20  # fewest shared points for the initial pair
    target_angle_deg: float = 5.0  # initial-pair parallax beyond which more angle does not help
    min_triangulation_angle_deg: float = 1.0  # a new point needs this much parallax between its views
    pnp_threshold_px: float = 4.0
    max_reprojection_px: float = 4.0  # reject a new point above this error in any registered view
    ba_growth: float = 1.25  # global bundle adjustment whenever the registered count grew by this factor
    ba_iterations: int = 15
    seed: int = 0

    def validate(self, prefix: str = "--config.solver.incremental.") -> None:
        """Raise :class:`InputError` naming the first setting that cannot work."""
        check_settings(prefix, [
            (self.min_common >= 5, "min_common", "must be >= 5 (a relative pose needs 5 points)"),
            (_finite(self.target_angle_deg) and self.target_angle_deg > 0, "target_angle_deg", "must be > 0"),
            (_finite(self.min_triangulation_angle_deg) and self.min_triangulation_angle_deg >= 0,
             "min_triangulation_angle_deg", "must be >= 0"),
            (_finite(self.pnp_threshold_px) and self.pnp_threshold_px > 0, "pnp_threshold_px", "must be > 0"),
            (_finite(self.max_reprojection_px) and self.max_reprojection_px > 0, "max_reprojection_px",
             "must be > 0"),
            (_finite(self.ba_growth) and self.ba_growth > 1, "ba_growth", "must be > 1"),
            (self.ba_iterations >= 1, "ba_iterations", "must be >= 1"),
        ], self)


@dataclass
class SolverConfig:
    """Default-mode calibration settings."""

    focal_factors: tuple[float, ...] = (0.6, 1.2, 2.4)
    """Focal hypotheses (x image width) of the incremental translating starts, after the homography and
    rotation-model estimates."""
    max_incremental_starts: int = 3
    """Most incremental (essential matrix + PnP) translating starts, after the freed rotation-only one."""
    screen_focal_agreement: float = 0.05
    """Stop trying translating starts once one screens to a focal this close (relative) to another fit's, from a
    start at least this far from that focal (a start that began there says nothing new)."""
    start_spacing: float = 0.15
    """Skip an incremental start from a focal hypothesis this close (relative) to one already tried or to a focal a
    fit reached (the cross-check from the freed fit's focal is always made): such a start mostly ends in that basin,
    and the hypotheses after it get the start instead (v43 facade without masks: the homography's 115 px and the
    rotation model's 113 px both ended at 106 px, the start from 0.6 x width at the true 240 px)."""
    linear_restart: bool = True
    """Also restart the freed rotation-only translating fit from its own rotations, with every translation and point
    solved again at once by linear least squares (calib.initialise.translations_from_rotations): where its
    translations stalled on their way from zero (a distant scene whose first frames took the whole motion), the
    restart reaches the minimum the start missed. Both fits compete on their scores."""
    extra_translating_starts: int = 0
    """After the starts that rule tries, try up to this many more incremental starts from the focals not yet tried
    (each distinct one once; 0: none). An extra start's fit is eligible only where its inlier share is at least
    that of the lowest-scoring earlier translating fit less extra_start_share_margin: the score caps what each
    outlier costs, so a fit that gives up structure can score lowest. The motion-mask estimation's intermediate
    calibrations use --config.masks-estimator.intermediate-extra-starts."""
    extra_start_share_margin: float = 0.05
    """See extra_translating_starts (a share: 0.05 is 5 percentage points)."""
    extra_starts_below_share: float = 0.75
    """The extra starts are tried only where the lowest-scoring earlier fit (scored among those fits alone) keeps
    less than this share of the observations as inliers (0: never; 1: unless it keeps all): a sign that those starts
    went wrong (s43 facade without masks: 64 %, at focal 128 px against 244.8)."""
    motion: Literal["auto", "static", "rotation", "translating"] = "auto"
    """Camera model: auto fits static, rotation-only and translating models to all frames and keeps the lowest
    robust BIC-like score (every model tried is listed in calibration.json); the others force that model."""
    outlier_sigmas: float = 3.0
    """Model selection: an observation further than this many noise sigmas from a model's prediction costs the same
    whatever its error (robust term of the score)."""
    min_parallax_sigmas: float = 80.0
    """A translating fit may be chosen only when the parallax it explains (90th percentile over its points) reaches
    this many noise sigmas: below it, track drift under a pure rotation could be explaining it. Measured with given
    masks (bench/RESULTS.md): the translating fits of tripod pans reach 93 sigmas but score 0.8-17 % above the rotation
    model, so the score turns them down; where a translating fit scored lower with 80-100 sigmas, the translation was
    real: s43 orbit distant 160 px (88: ATE 16.1 % as a rotation, 2.1 % translating), DAVIS bmx-trees (97: translating
    as with estimated masks) and two hand-held rotations (within the rotation targets either way). 60 also takes a
    hand-held rotation whose rotation error grows sixfold."""
    parallax_warning_fraction: float = 0.85
    """Warn when a translating fit that scored lower than the chosen model was kept out by the parallax floor with
    a parallax of at least this fraction of it: a close call (hand-held rotations, which do move a little: one of 18
    rendered ones, at 0.94 of the floor; no tripod pan). 1 turns the warning off."""
    close_score_fraction: float = 0.02
    """Two models whose scores differ by less than this fraction of the best score are a near tie: the simpler one
    (static, then rotation, then translating) is kept and a warning says so; between two fits of one model, see
    tie_inlier_share_margin."""
    tie_inlier_share_margin: float = 0.05
    """Between near-tied fits of one model, one that keeps a share of the observations as inliers larger by more than
    this is preferred (else the lower score wins): the score caps outliers, so discarding a tenth of the points
    costs little (s27 orbit distant without masks: 86.5 % against 99.7 % kept, 0.6 % of the score apart)."""
    min_inlier_share: float = 0.5
    """Warn when the chosen model keeps fewer than this fraction of the observations."""
    min_frame_inliers: int = 6
    """A model registers a frame when at least this many of the frame's observations (all, when it has fewer) are
    its inliers; in auto mode a rotation or translating fit that does not register every frame cannot be chosen
    (unless no fit does)."""
    static_rms_fraction: float = 0.002
    """Skip the translating fits when the static model beats the rotation-only one and its RMS residual is below
    this fraction of the image diagonal."""
    static_focal_factor: float = 1.0
    """Focal (x image width) reported for a static camera, where the focal is unobservable."""
    rotation_translation_prior: float = 100.0
    """Rotation-dominant video: weight pulling translations towards 0 in the final bundle adjustment."""
    outlier_px: float = 3.0
    """Observations above max(this, 3 x median) reprojection error are dropped before the final adjustment."""
    track_outlier_factor: float = 10.0
    """Whole tracks whose mean reprojection error exceeds this many times the median track's are dropped before
    the final adjustment (points sliding along edges)."""
    loss: str = "cauchy"
    """Robust loss of the final bundle adjustment: huber, cauchy or l2."""
    loss_scale_px: float = 1.0
    """Largest scale of the robust loss (pixels); it shrinks to 1.5 x the median error as outliers go."""
    min_loss_scale_px: float = 0.1
    """Smallest scale of the robust loss (pixels)."""
    refine_k1: bool = False
    """Also estimate one radial distortion coefficient k1."""
    final_iterations: int = 100
    """Iterations of the final global bundle adjustment."""
    screen_iterations: int = 30
    """Iterations of the one-round adjustment that screens each translating start before model selection (the
    winner is then completed with final_iterations)."""
    max_keyframes: int = 150
    """Longer videos are first calibrated on this many evenly spaced keyframes (0: all frames at once)."""
    long_final_iterations: int = 15
    """Iterations of each all-frames adjustment after the keyframes (one outlier-rejection round)."""
    long_linear_solver: Literal["pcg", "direct"] = "pcg"
    """Linear solver of that all-frames adjustment: pcg (conjugate gradients on the implicit reduced camera system,
    time linear in the observations) or direct (LU of the explicit system, whose fill grows with the square of the
    track length in frames)."""
    incremental: IncrementalOptions = field(default_factory=IncrementalOptions)
    """Incremental registration settings."""

    def validate(self, prefix: str = "--config.solver.") -> None:
        """Raise :class:`InputError` naming the first setting that cannot work."""
        factors = tuple(self.focal_factors)
        check_settings(prefix, [
            (len(factors) >= 1 and _finite(*factors) and all(f > 0 for f in factors), "focal_factors",
             "give at least one factor > 0 (e.g. 0.6 1.2 2.4): without one the focal is not searched"),
            (self.max_incremental_starts >= 0, "max_incremental_starts", "must be >= 0"),
            (_finite(self.start_spacing) and 0 <= self.start_spacing < 1, "start_spacing", "must be in [0, 1)"),
            (self.extra_translating_starts >= 0, "extra_translating_starts", "must be >= 0 (0: none)"),
            (_finite(self.extra_start_share_margin) and 0 <= self.extra_start_share_margin <= 1,
             "extra_start_share_margin", "must be in [0, 1]"),
            (_finite(self.extra_starts_below_share) and 0 <= self.extra_starts_below_share <= 1,
             "extra_starts_below_share", "must be in [0, 1] (1: always)"),
            (_finite(self.screen_focal_agreement) and self.screen_focal_agreement > 0, "screen_focal_agreement",
             "must be > 0"),
            (self.motion in ("auto", "static", "rotation", "translating"), "motion",
             "must be auto, static, rotation or translating"),
            (_finite(self.outlier_sigmas) and self.outlier_sigmas > 0, "outlier_sigmas", "must be > 0"),
            (_finite(self.min_parallax_sigmas) and self.min_parallax_sigmas >= 0, "min_parallax_sigmas",
             "must be >= 0"),
            (_finite(self.parallax_warning_fraction) and 0 <= self.parallax_warning_fraction <= 1,
             "parallax_warning_fraction", "must be in [0, 1]"),
            (_finite(self.close_score_fraction) and self.close_score_fraction >= 0, "close_score_fraction",
             "must be >= 0"),
            (_finite(self.tie_inlier_share_margin) and 0 <= self.tie_inlier_share_margin <= 1,
             "tie_inlier_share_margin", "must be in [0, 1]"),
            (_finite(self.min_inlier_share) and 0 <= self.min_inlier_share <= 1, "min_inlier_share",
             "must be in [0, 1]"),
            (self.min_frame_inliers >= 1, "min_frame_inliers", "must be >= 1"),
            (_finite(self.static_rms_fraction) and self.static_rms_fraction >= 0, "static_rms_fraction",
             "must be >= 0"),
            (_finite(self.static_focal_factor) and self.static_focal_factor > 0, "static_focal_factor",
             "must be > 0"),
            (_finite(self.rotation_translation_prior) and self.rotation_translation_prior >= 0,
             "rotation_translation_prior", "must be >= 0"),
            (_finite(self.outlier_px) and self.outlier_px > 0, "outlier_px", "must be > 0"),
            (_finite(self.track_outlier_factor) and self.track_outlier_factor >= 1, "track_outlier_factor",
             "must be >= 1"),
            (self.loss in LOSSES, "loss", f"must be one of {', '.join(LOSSES)}"),
            (_finite(self.loss_scale_px) and self.loss_scale_px > 0, "loss_scale_px", "must be > 0"),
            (_finite(self.min_loss_scale_px) and 0 < self.min_loss_scale_px <= self.loss_scale_px,
             "min_loss_scale_px", "must be in (0, loss_scale_px]"),
            (self.final_iterations >= 1, "final_iterations", "must be >= 1"),
            (self.screen_iterations >= 1, "screen_iterations", "must be >= 1"),
            (self.long_linear_solver in ("pcg", "direct"), "long_linear_solver", "must be pcg or direct"),
            (self.max_keyframes == 0 or self.max_keyframes >= 3, "max_keyframes", "must be 0 (all frames) or >= 3"),
            (self.long_final_iterations >= 1, "long_final_iterations", "must be >= 1"),
        ], self)
        self.incremental.validate(prefix + "incremental.")


@dataclass
class PaperConfig:
    """Paper-mode optimisation settings (learning rates as in the paper)."""

    iterations: int = 2000
    """Adam iterations."""
    lr_quat: float = 0.01
    """Learning rate of the per-frame quaternions."""
    lr_trans: float = 0.01
    """Learning rate of the per-frame translations."""
    lr_focal: float = 1.0
    """Learning rate of the shared focal (pixels)."""
    lr_points: float = 0.01
    """Learning rate of the 3D points."""
    focal_init_factor: float = 1.0
    """Initial focal (x image width)."""
    distance_weight: float = 1.0
    """Weight of the pairwise-distance term."""
    depth_weight: float = 1.0
    """Weight of the ReLU(-depth) term."""
    init_noise: float = 0.01
    """Standard deviation of the random initial rotations (quaternion noise) and translations."""
    seed: int = 0
    """Random seed of the initialisation."""
    log_every: int = 50
    """Record the loss every this many iterations."""

    def validate(self, prefix: str = "--config.paper.") -> None:
        """Raise :class:`InputError` naming the first setting that cannot work."""
        rates = ("lr_quat", "lr_trans", "lr_focal", "lr_points", "distance_weight", "depth_weight", "init_noise")
        check_settings(prefix, [
            (self.iterations >= 1, "iterations", "must be >= 1"),
            *[(_finite(getattr(self, name)) and getattr(self, name) >= 0, name, "must be >= 0") for name in rates],
            (_finite(self.focal_init_factor) and self.focal_init_factor > 0, "focal_init_factor", "must be > 0"),
            (self.log_every >= 1, "log_every", "must be >= 1"),
        ], self)


@dataclass
class CalibrationConfig:
    """Self-calibration of a monocular video (SPE + cameras, one focal and the structural 3D points)."""

    mode: Literal["default", "paper"] = "default"
    """default: robust initialisation + bundle adjustment; paper: the published joint Adam optimisation."""
    spe: SpeConfig = field(default_factory=SpeConfig)
    """Structural points extraction."""
    solver: SolverConfig = field(default_factory=SolverConfig)
    """Default-mode solver settings."""
    paper: PaperConfig = field(default_factory=PaperConfig)
    """Paper-mode settings."""
    masks: Literal["auto", "given", "none"] = "auto"
    """Motion masks: auto uses the scene's masks/ when it has one and estimates them otherwise (no learned
    weights: sc4dgs_ns/masks/); given requires masks/; none calibrates on every point. The masks are written to
    <output>/masks/ (copy a corrected folder to <scene>/masks/ to have it used; the calibration then uses it as it
    is, where estimated masks reach it snapped less far: calibration_band_fraction)."""
    masks_estimator: MaskEstimatorConfig = field(default_factory=MaskEstimatorConfig)
    """Settings of the motion-mask estimation (masks=auto without masks/)."""
    min_points_per_frame: int = 8
    """A frame with fewer tracked structural points than this is left out of the calibration and then registered on
    its own points or, with too few, interpolated between its neighbours (the warning names it); when that is half
    the frames or more, or in paper mode, it is an input error naming them."""
    use_cache: bool = True
    """Return the previous result when the frames, masks and config are unchanged."""
    reference: Optional[Path] = None
    """Reference cameras (transforms.json or COLMAP sparse/0), only for the trajectory plot and the metrics in
    calibration.json; default: the scene's gt_transforms.json when present. Never used by the calibration."""

    def validate(self, prefix: str = "--config.") -> None:
        """Check every setting before any work (SPE, solver, paper mode): :class:`InputError` naming the first one
        that cannot work, as ``prefix`` + its name (``--config.`` for sc4dgs-calibrate)."""
        check_settings(prefix, [
            (self.mode in ("default", "paper"), "mode", "must be default or paper"),
            (self.min_points_per_frame >= 3, "min_points_per_frame", "must be >= 3"),
            (self.masks in MASK_MODES, "masks", "must be auto, given or none"),
        ], self)
        self.masks_estimator.validate(prefix + "masks-estimator.")
        self.spe.validate()
        self.solver.validate(prefix + "solver.")
        self.paper.validate(prefix + "paper.")

    def to_json(self) -> dict:
        def conv(v):
            if isinstance(v, Path):
                return str(v)
            if isinstance(v, dict):
                return {k: conv(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [conv(x) for x in v]
            return v

        return conv(dataclasses.asdict(self))
