"""``sc4dgs-calibrate``: structural points + self-calibration of a scene -> transforms.json, sparse/0, ... .

Only the settings are imported at module load (no solver, no torch), so ``--help`` answers at once."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.errors import run_cli


@dataclass
class CalibrateArgs:
    """Self-calibrate the cameras, the shared focal and the structural 3D points of a monocular video."""

    data: Path
    """Scene folder (images/ + optional masks/), video, DAVIS or nerfies layout."""
    output: Optional[Path] = None
    """Output folder (default <scene>/sc4dgs/)."""
    max_frames: int = 0
    """Video input: keep at most this many frames, evenly spread over the clip (0: every frame)."""
    target_fps: float = 0.0
    """Video input: decode at this frame rate (0: the video's own)."""
    max_long_side_px: int = 960
    """Video input: resize frames whose long side is larger (0: keep the video's size). Image folders are read as
    given."""
    config: CalibrationConfig = field(default_factory=CalibrationConfig)
    """Calibration settings."""


def main(args: CalibrateArgs) -> None:
    from rich.console import Console

    from sc4dgs_ns.calib.pipeline import calibrate_scene
    from sc4dgs_ns.frames import VideoOptions

    console = Console()
    video = VideoOptions(max_frames=args.max_frames, target_fps=args.target_fps,
                         max_long_side_px=args.max_long_side_px)
    result = calibrate_scene(args.data, args.output, args.config, progress=True, video=video)
    cached = " (cached)" if result.cached else ""
    console.print(f"[bold]calibration{cached}[/bold] ({result.mode} mode): {result.message}")
    console.print(f"  focal {result.focal_px:.2f} px, reprojection error mean {result.mean_error_px:.3f} px, "
                  f"median {result.median_error_px:.3f} px over {len(result.cameras)} frames")
    if result.metrics:
        m = result.metrics
        console.print(f"  vs reference: focal error {100 * m['focal_relative_error']:.2f} %, ATE {m['ate']:.4g} "
                      f"({100 * m['ate_relative']:.2f} % of the extent), RPE rot median "
                      f"{m['rpe_rotation_deg_median']:.3f} deg, rotation error median "
                      f"{m['rotation_error_deg_median']:.3f} deg")
    console.print(f"  outputs in {result.output_dir}: transforms.json, sparse/0/, structural_points.ply, "
                  "trajectory.png, calibration.json")


def entrypoint() -> None:
    import tyro

    run_cli(lambda: main(tyro.cli(CalibrateArgs)))


if __name__ == "__main__":
    entrypoint()
