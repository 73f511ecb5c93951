"""``sc4dgs-spe``: extract structural points from a video or image folder -> ``tracks.npz``, ``tracks.png``,
``tracks.mp4``."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

from sc4dgs_ns.calib.config import CALIBRATION_FILE
from sc4dgs_ns.cli.video_args import VideoArgs
from sc4dgs_ns.errors import InputError, run_cli
from sc4dgs_ns.spe.config import SPE_OUTPUTS, TRACKS_FILE, SpeConfig


@dataclass(kw_only=True)
class SpeArgs(SpeConfig, VideoArgs):
    """Extract structural points (Canny edges ∩ gradient maxima, minus the motion mask, tracked forward) from a scene
    and write tracks.npz plus pictures of them."""

    data: Path
    """Scene: folder with images/ (+ masks/), a video file, a DAVIS folder or a nerfies-style dataset."""
    output: Optional[Path] = None
    """Output folder (default <scene>/sc4dgs/)."""


def stale_calibration_note(output_dir: Path) -> Optional[str]:
    """A one-line note when ``output_dir`` holds a calibration made from other tracks than its ``tracks.npz``."""
    from sc4dgs_ns.io_utils import sha256_file

    try:
        recorded = json.loads((output_dir / CALIBRATION_FILE).read_text())["outputs"][TRACKS_FILE]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    if recorded == sha256_file(output_dir / TRACKS_FILE):
        return None
    return (f"{output_dir / CALIBRATION_FILE} was made from other tracks: it is no longer used; sc4dgs-calibrate "
            "(or ns-train) will calibrate again")


def main(args: SpeArgs) -> Path:
    """Check the settings and the output folder, run SPE and print where the outputs are."""
    from rich.console import Console

    from sc4dgs_ns.frames import default_output_dir
    from sc4dgs_ns.io_utils import ensure_writable_dir, output_lock, remove_stale_temps
    from sc4dgs_ns.spe.extract import run_spe

    config = SpeConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(SpeConfig)})
    config.validate()
    if not args.data.exists():
        raise InputError(f"--data {args.data}: not found; give a scene folder or a video")
    output = Path(args.output) if args.output is not None else default_output_dir(args.data)
    ensure_writable_dir(output)
    with output_lock(output):
        remove_stale_temps(output, [*SPE_OUTPUTS, "frames", "write-test"])
        path = run_spe(args.data, output, config, progress=True, video=args.video_options())
    Console().print(f"wrote {path}, {path.parent / 'tracks.png'} and {path.parent / 'tracks.mp4'}")
    note = stale_calibration_note(output)
    if note:
        Console(stderr=True).print(f"note: {note}", highlight=False, soft_wrap=True)
    return path


def entrypoint() -> None:
    """Console script ``sc4dgs-spe``."""
    import logging

    import tyro
    from rich.logging import RichHandler

    logging.basicConfig(level=logging.WARNING, format="%(message)s", handlers=[RichHandler(show_path=False)])
    run_cli(lambda: main(tyro.cli(SpeArgs)))


if __name__ == "__main__":
    entrypoint()
