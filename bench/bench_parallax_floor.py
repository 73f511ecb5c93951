"""The model selection's parallax floor (``--config.solver.min-parallax-sigmas``) against rendered scenes: each scene's
tracks (SPE with its given masks) are solved once per floor, and the row gives the model, the focal error, the ATE
(% of the trajectory's extent) and the median rotation error against the generator's cameras per floor, plus, for a
rotation chosen at the first floor, every translating fit that the floor kept out: its parallax as a fraction of
the floor and its score against the rotation's (negative: it scored lower).

    .venv/bin/python bench/bench_parallax_floor.py --floors 100 80 60 --rotation-seeds 700 715 \\
        --scenes /tmp/diag/v/v43-orbit-distant-160px-30f-patches-f100-ss2-n2-2obj --out /tmp/floor.jsonl

``--rotation-seeds A B`` renders the rotation-class scenes of the calibration panel (tests/calib/panel.py: tripod
pans and hand-held rotations, up to 480 px and 60 frames) for the seeds A..B-1 into ``--workdir``; ``--scenes`` adds
generated scene folders (images/, masks/, gt_transforms.json; e.g. bench_mask_panel.py's). Rows are appended to
``--out`` (JSON lines) and printed.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pickle
import re
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from sc4dgs_ns.calib.config import CalibrationConfig
from sc4dgs_ns.calib.export import camera_set
from sc4dgs_ns.calib.metrics import camera_metrics, read_cameras
from sc4dgs_ns.calib.pipeline import solve_tracks, tracks_dict
from sc4dgs_ns.frames import load_frames
from sc4dgs_ns.spe.extract import extract_structural_points
from sc4dgs_ns.synth.generate import generate_scene

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "calib"))
from panel import draw_scene  # noqa: E402

FLOOR_NOTE = re.compile(r"noise sigmas \(([\d.]+) px\)")


def scene_tracks(scene: Path, cache_dir: Path) -> dict:
    """SPE tracks of ``scene`` with its given masks (cached in ``cache_dir`` by the scene's folder and the SPE
    settings)."""
    key = hashlib.sha256(f"{scene.resolve()}|{CalibrationConfig().spe}".encode()).hexdigest()[:12]
    cache = cache_dir / f"{scene.name}-{key}.pkl"
    if cache.exists():
        return pickle.loads(cache.read_bytes())
    tracks = tracks_dict(extract_structural_points(load_frames(scene), CalibrationConfig().spe))
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = cache.with_suffix(".tmp")
    tmp.write_bytes(pickle.dumps(tracks))
    tmp.replace(cache)
    return tracks


def floor_row(scene: Path, floors: list[float], cache_dir: Path) -> dict:
    """The scene's row: per floor the model and its errors; the translating fits the first floor kept out."""
    tracks = scene_tracks(scene, cache_dir)
    reference = read_cameras(scene / "gt_transforms.json")
    width, height = (int(v) for v in np.asarray(tracks["image_size"]).ravel()[:2])
    base = CalibrationConfig(use_cache=False, masks="given")
    row: dict = {"scene": scene.name}
    for floor in floors:
        result, _ = solve_tracks(tracks, replace(base, solver=replace(base.solver, min_parallax_sigmas=floor)))
        n = len(result.w2c)
        pred = camera_set(result.w2c, result.focal_px, result.cx, result.cy, width, height,
                          list(reference.file_paths)[:n], np.linspace(0, 1, n))
        m = camera_metrics(pred, reference)
        row[f"floor_{floor:g}"] = {"motion": result.motion, "focal_err_pct": round(100 * m.focal_relative_error, 3),
                                   "ate_pct": round(100 * m.ate_relative, 3),
                                   "rot_err_deg": round(m.rotation_error_deg_median, 3), "warning": result.warning}
        if floor == floors[0] and result.motion == "rotation":
            rotation = min(f["score"] for f in result.models if f["model"] == "rotation")
            row["kept_out"] = [
                {"parallax_of_floor": round(f["parallax_px"] / float(FLOOR_NOTE.search(f["note"]).group(1)), 2),
                 "score_vs_rotation_pct": round(100 * (f["score"] - rotation) / abs(rotation), 1)}
                for f in result.models if f["model"] == "translating" and FLOOR_NOTE.search(f["note"])]
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--floors", type=float, nargs="+", default=[100.0, 80.0])
    parser.add_argument("--rotation-seeds", type=int, nargs=2, default=None, help="first and last+1 seed")
    parser.add_argument("--scenes", type=Path, nargs="*", default=[])
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/sc4dgs_parallax_floor"))
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    scenes = list(args.scenes)
    if args.rotation_seeds:
        for k, seed in enumerate(range(*args.rotation_seeds)):
            drawn = draw_scene(seed, "rotation", k, max_width=480, max_frames=60)
            folder = args.workdir / "scenes" / drawn.name
            if not (folder / "gt.json").exists():
                generate_scene(drawn.config, folder, show_progress=False)
            scenes.append(folder)
    for scene in scenes:
        row = floor_row(scene, args.floors, args.workdir / "tracks")
        with args.out.open("a") as out:
            out.write(json.dumps(row) + "\n")
        print(row["scene"], {k: v for k, v in row.items() if k != "scene"}, flush=True)


if __name__ == "__main__":
    main()
