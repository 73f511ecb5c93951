"""Calibration settings and output file names: plain dataclasses that import no solver, so that nerfstudio's
dataparser discovery (which imports ``sc4dgs_ns.ns.dataparser``) and ``--help`` stay light. Docstrings under the
fields become the CLI help (``--config.solver.*``, ``--config.paper.*``, ``--config.spe.*``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

from sc4dgs_ns.spe.config import TRACKS_FILE, SpeConfig  # noqa: F401  (re-exported)

CALIBRATION_FILE = "calibration.json"
TRANSFORMS_FILE = "transforms.json"
COLMAP_DIR = "sparse/0"
PLY_FILE = "structural_points.ply"
POINTS_FILE = "structural_points.npz"
TRAJECTORY_FILE = "trajectory.png"
CACHE_VERSION = 1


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


@dataclass
class SolverConfig:
    """Default-mode calibration settings."""

    focal_factors: tuple[float, ...] = (0.6, 1.2, 2.4)
    """Focal hypotheses (x image width) tried besides the homography estimate; the lowest final cost wins."""
    focal_agreement: float = 0.005
    """Stop trying hypotheses once two converge to focals this close (relative)."""
    static_motion_px: float = 1.0
    """A video whose tracks move less than this (median first-to-last displacement) is a static camera."""
    static_focal_factor: float = 1.0
    """Focal (x image width) reported for a static camera, where the focal is unobservable."""
    rotation_inlier_ratio: float = 0.9
    """Treat the video as rotation-dominant when one homography explains this fraction of the tracks shared by the
    widest-baseline frame pair (within homography_threshold_px)..."""
    homography_threshold_px: float = 1.5
    """Inlier threshold of that homography test (pixels)."""
    min_parallax_deg: float = 0.5
    """...or when no frame pair has this much parallax."""
    rotation_translation_prior: float = 100.0
    """Rotation-dominant video: weight pulling translations towards 0 in the final bundle adjustment."""
    outlier_px: float = 3.0
    """Observations above max(this, 3 x median) reprojection error are dropped before the final adjustment."""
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
    min_points_per_frame: int = 8
    """A frame with fewer tracked structural points than this cannot be calibrated (input error naming it)."""
    use_cache: bool = True
    """Return the previous result when the frames, masks and config are unchanged."""
    reference: Optional[Path] = None
    """Reference cameras (transforms.json or COLMAP sparse/0), only for the trajectory plot and the metrics in
    calibration.json; default: the scene's gt_transforms.json when present. Never used by the calibration."""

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
