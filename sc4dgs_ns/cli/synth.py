"""``sc4dgs-synth``: render a synthetic dynamic scene with exact ground truth (cameras, depth, masks)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from sc4dgs_ns.errors import InputError, run_cli
from sc4dgs_ns.synth.config import SynthConfig


@dataclass(kw_only=True)
class SynthArgs(SynthConfig):
    """Render a synthetic dynamic scene (images/, masks/, depth/, gt_transforms.json, gt.json) into a folder."""

    output: Path
    """Scene folder to create."""
    overwrite: bool = False
    """Replace the output folder if it already exists and is not empty."""


def main(args: SynthArgs) -> Path:
    """Check the output folder, render the scene and print where it is."""
    from rich.console import Console

    from sc4dgs_ns.synth.generate import generate_scene

    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise InputError(f"--output: {out} is a file; give a folder path")
    if out.is_dir() and any(out.iterdir()) and not args.overwrite:
        raise InputError(f"--output: {out} exists and is not empty; pass --overwrite or choose another folder")
    fields = {k: getattr(args, k) for k in SynthConfig.__dataclass_fields__}
    config = SynthConfig(**fields)
    generate_scene(config, out, show_progress=True)
    Console().print(f"wrote {config.resolved_num_frames()} frames ({config.preset}, {config.width}x{config.height}) "
                    f"to {out}")
    return out


def entrypoint() -> None:
    """Console script ``sc4dgs-synth``."""
    import tyro

    run_cli(lambda: main(tyro.cli(SynthArgs)))


if __name__ == "__main__":
    entrypoint()
