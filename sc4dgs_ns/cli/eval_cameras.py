"""``sc4dgs-eval-cameras``: accuracy of predicted cameras against reference cameras (Sim3-aligned ATE, RPE, rotation
and focal errors)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from sc4dgs_ns.errors import InputError, run_cli


@dataclass
class EvalCamerasArgs:
    """Compare predicted cameras with reference cameras (see sc4dgs_ns.calib.metrics for the conventions)."""

    pred: Path
    """Predicted cameras: transforms.json or a COLMAP model folder (sparse/0)."""
    ref: Path
    """Reference cameras: gt_transforms.json / transforms.json or a COLMAP model folder."""
    output: Optional[Path] = None
    """Also write the metrics to this JSON file."""


def main(args: EvalCamerasArgs) -> dict:
    from rich.console import Console
    from rich.table import Table

    from sc4dgs_ns.calib.metrics import camera_metrics, match_frames, read_cameras
    from sc4dgs_ns.io_utils import write_json_atomic

    for name, path in (("--pred", args.pred), ("--ref", args.ref)):
        if not path.exists():
            raise InputError(f"{name} {path}: not found; give a transforms.json or a COLMAP sparse/0 folder")
    pred, ref = match_frames(read_cameras(args.pred), read_cameras(args.ref))
    metrics = camera_metrics(pred, ref).to_dict()
    table = Table(title=f"cameras: {args.pred} vs {args.ref}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in metrics.items():
        table.add_row(key, f"{value:.6g}" if isinstance(value, float) else str(value))
    Console().print(table)
    if args.output is not None:
        write_json_atomic(args.output, metrics)
    return metrics


def entrypoint() -> None:
    import tyro

    run_cli(lambda: main(tyro.cli(EvalCamerasArgs)))


if __name__ == "__main__":
    entrypoint()
