"""``sc4dgs-calibrate``: structural points + self-calibration of a scene -> transforms.json, sparse/0, ... .

Only the settings are imported at module load (no solver, no torch), so ``--help`` answers at once."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.cli.video_args import VideoArgs
from sc4dgs_ns.errors import run_cli


@dataclass(kw_only=True)
class CalibrateArgs(VideoArgs):
    """Self-calibrate the cameras, the shared focal and the structural 3D points of a monocular video."""

    data: Path
    """Scene folder (images/ + optional masks/), video, DAVIS or nerfies layout."""
    output: Optional[Path] = None
    """Output folder (default <scene>/sc4dgs/)."""
    config: CalibrationConfig = field(default_factory=CalibrationConfig)
    """Calibration settings."""


def main(args: CalibrateArgs) -> None:
    from rich.console import Console

    from sc4dgs_ns.calib.pipeline import calibrate_scene

    console = Console()
    result = calibrate_scene(args.data, args.output, args.config, progress=True, video=args.video_options())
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
