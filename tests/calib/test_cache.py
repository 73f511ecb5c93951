"""The calibration cache is all or nothing (issue 12, item 1): a run killed, interrupted or failing at any write,
a lone sc4dgs-spe run, or any damaged output never yields a "(cached)" result that differs from a clean run's."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

from sc4dgs_ns.calib.config import CALIBRATION_FILE, TRACKS_FILE, CalibrationConfig
from sc4dgs_ns.calib.pipeline import calibrate_scene, load_cached
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.io_utils import LOCK_FILE, sha256_file
from sc4dgs_ns.spe.config import SpeConfig

ROOT = Path(__file__).resolve().parents[2]
OTHER_SPE = SpeConfig(points_per_frame=60, reseed_threshold=50)
OTHER_SPE_ARGS = ["--config.spe.points-per-frame", "60", "--config.spe.reseed-threshold", "50"]


def fingerprint(out: Path) -> dict:
    """What a user gets from an output folder: every recorded file's SHA-256 and the headline numbers."""
    summary = json.loads((out / CALIBRATION_FILE).read_text())
    files = {name: sha256_file(out / name) for name in summary["outputs"]}
    return {"files": files, "focal_px": summary["focal_px"], "cache_key": summary["cache_key"],
            "metrics": summary["metrics_vs_reference"], "num_observations": summary["num_observations"]}


def temp_files(out: Path) -> list[Path]:
    return [p for p in out.rglob(".*") if p.name != LOCK_FILE]


@pytest.fixture(scope="module")
def runs(small_orbit, tmp_path_factory):
    """Clean results of the default settings (A) and of other SPE settings (B); every output folder of this module
    is a sibling of these, so the frame paths written into transforms.json (and the cache keys) are the same."""
    base = tmp_path_factory.mktemp("cache")
    clean_a = base / "clean_a"
    clean_b = base / "clean_b"
    calibrate_scene(small_orbit, clean_a, CalibrationConfig(), progress=False)
    calibrate_scene(small_orbit, clean_b, CalibrationConfig(spe=OTHER_SPE), progress=False)
    return {"scene": small_orbit, "base": base, "a": clean_a, "b": clean_b, "fp_a": fingerprint(clean_a),
            "fp_b": fingerprint(clean_b)}


def assert_cache_honest(out: Path, runs: dict) -> list[str]:
    """For both settings: a cached result there is exactly the clean one; returns which settings were cached."""
    cached = []
    for name in ("a", "b"):
        result, _ = load_cached(out, runs[f"fp_{name}"]["cache_key"])
        if result is not None:
            assert fingerprint(out) == runs[f"fp_{name}"], f"cached result in {out} differs from clean run {name}"
            cached.append(name)
    return cached


@contextmanager
def after_each_write(callback):
    """Call ``callback(count)`` after every rename into place (every output is written as temp + rename)."""
    real_replace = os.replace
    count = [0]

    def replace(src, dst):
        real_replace(src, dst)
        count[0] += 1
        callback(count[0])

    with mock.patch.object(os, "replace", replace):
        yield count


def test_stopped_at_any_write_never_gives_a_mixed_cached_result(runs):
    """Item 1b: a run with other settings stopped after any of its writes (the folder state a kill leaves there),
    then the cache is asked for either settings' result: cached only when every file is that run's."""
    out = runs["base"] / "sweep"
    shutil.copytree(runs["a"], out)
    states = [runs["base"] / "sweep_0"]
    shutil.copytree(out, states[0])

    def snapshot(count: int) -> None:
        states.append(runs["base"] / f"sweep_{count}")
        shutil.copytree(out, states[-1])

    with after_each_write(snapshot) as writes:
        calibrate_scene(runs["scene"], out, CalibrationConfig(spe=OTHER_SPE), progress=False)
    assert writes[0] >= 8  # tracks, pictures, transforms, COLMAP model, PLY, points, plot, calibration.json
    verdicts = [assert_cache_honest(state, runs) for state in states]
    assert verdicts[0] == ["a"] and verdicts[-1] == ["b"]
    assert all(v == [] for v in verdicts[1:-1]), verdicts  # every state in between is a mixture: never cached


def test_failure_at_a_write_leaves_no_temp_files_and_the_next_run_recomputes(runs):
    out = runs["base"] / "fail"
    shutil.copytree(runs["a"], out)

    def fail(count: int) -> None:
        if count == 5:
            raise OSError(28, "No space left on device")

    with after_each_write(fail), pytest.raises(OSError):
        calibrate_scene(runs["scene"], out, CalibrationConfig(spe=OTHER_SPE), progress=False)
    assert temp_files(out) == [] and assert_cache_honest(out, runs) == []
    again = calibrate_scene(runs["scene"], out, CalibrationConfig(), progress=False)
    assert not again.cached and fingerprint(out) == runs["fp_a"]


def _fault_run(k: int, mode: str, out: Path, scene: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", MPLBACKEND="Agg")
    return subprocess.run([sys.executable, str(Path(__file__).parent / "fault_runner.py"), str(k), mode,
                           "sc4dgs_ns.cli.calibrate", "--data", str(scene), "--output", str(out), *OTHER_SPE_ARGS],
                          capture_output=True, text=True, timeout=300, env=env)


@pytest.mark.parametrize("k", [5, 8])
def test_sigkill_mid_run_then_clean_result(runs, k):
    """SIGKILL just before the k-th rename (after SPE's tracks.npz; inside the export): the temp file it leaves is
    removed by the next run, which does not trust the mixture."""
    out = runs["base"] / f"kill{k}"
    shutil.copytree(runs["a"], out)
    killed = _fault_run(k, "kill", out, runs["scene"])
    assert killed.returncode == -9, killed.stderr
    assert temp_files(out), "the kill should leave a temporary file behind"
    assert assert_cache_honest(out, runs) == []
    again = calibrate_scene(runs["scene"], out, CalibrationConfig(), progress=False)
    assert not again.cached and fingerprint(out) == runs["fp_a"]
    assert temp_files(out) == []


def test_ctrl_c_prints_one_line_exits_130_and_cleans_up(runs):
    """Item 7 / 1b: Ctrl-C during the export: one line, exit 130, no traceback, no temp file, nothing cached."""
    out = runs["base"] / "interrupt"
    shutil.copytree(runs["a"], out)
    stopped = _fault_run(6, "interrupt", out, runs["scene"])
    assert stopped.returncode == 130
    assert stopped.stderr.strip().splitlines()[-1] == "interrupted" and "Traceback" not in stopped.stderr
    assert temp_files(out) == [] and assert_cache_honest(out, runs) == []


def test_every_damaged_cache_file_is_detected(runs, tmp_path):
    """Item 1: garbage over any recorded output (or calibration.json itself) is never reported as cached."""
    out = runs["base"] / "damaged"
    shutil.copytree(runs["a"], out)
    key = runs["fp_a"]["cache_key"]
    names = [*runs["fp_a"]["files"], CALIBRATION_FILE]
    for name in names:
        path = out / name
        original = path.read_bytes()
        path.write_bytes(original[: len(original) // 2] + b"garbage")
        result, why = load_cached(out, key)
        assert result is None and name.split("/")[-1] in why and "\n" not in why, (name, why)
        path.write_bytes(original)
    assert load_cached(out, key)[0] is not None
    (out / "structural_points.ply").unlink()
    assert "missing" in load_cached(out, key)[1]


def test_damaged_file_reported_in_one_line_and_recomputed(runs, capsys):
    out = runs["base"] / "damaged_run"
    shutil.copytree(runs["a"], out)
    (out / TRACKS_FILE).write_bytes(b"garbage")
    result = calibrate_scene(runs["scene"], out, CalibrationConfig(), progress=False)
    warnings = [line for line in capsys.readouterr().err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "tracks.npz" in warnings[0]
    assert not result.cached and fingerprint(out) == runs["fp_a"]


def test_failed_run_with_white_masks_then_restored_is_not_cached(runs, tmp_path):
    """Item 1a: all-white masks make a run fail after SPE rewrote tracks.npz; with the masks restored the next run
    must not say "(cached)" over a tracks.npz with no observations."""
    scene = tmp_path / "scene"
    shutil.copytree(runs["scene"], scene)
    out = tmp_path / "out"
    calibrate_scene(scene, out, CalibrationConfig(), progress=False)
    before = fingerprint(out)
    masks = sorted((scene / "masks").glob("*.png"))
    kept = {p: p.read_bytes() for p in masks}
    from PIL import Image

    for p in masks:
        Image.fromarray(np.full((72, 96), 255, np.uint8)).save(p)
    with pytest.raises(InputError):
        calibrate_scene(scene, out, CalibrationConfig(), progress=False)
    for p, data in kept.items():
        p.write_bytes(data)
    again = calibrate_scene(scene, out, CalibrationConfig(), progress=False)
    assert not again.cached and fingerprint(out) == before
    with np.load(out / TRACKS_FILE) as tracks:
        assert (tracks["point_ids"] >= 0).sum() > 0


def test_spe_alone_then_calibrate_is_not_cached(runs, capsys):
    """Item 1c: sc4dgs-spe with other settings over a calibration says the calibration is stale; the next
    calibration recomputes instead of reporting "(cached)" over another point set."""
    from sc4dgs_ns.cli.spe import SpeArgs
    from sc4dgs_ns.cli.spe import main as spe_main

    out = runs["base"] / "spe_alone"
    shutil.copytree(runs["a"], out)
    spe_main(SpeArgs(data=runs["scene"], output=out, points_per_frame=60, reseed_threshold=50))
    assert "no longer used" in capsys.readouterr().err
    assert assert_cache_honest(out, runs) == []
    result = calibrate_scene(runs["scene"], out, CalibrationConfig(), progress=False)
    assert not result.cached and fingerprint(out) == runs["fp_a"]


def test_reference_content_decides_whether_metrics_are_current(runs, tmp_path):
    """Item 5: the reference is part of the cache key; a malformed one warns, disables evaluation, never fails."""
    scene = tmp_path / "scene"
    shutil.copytree(runs["scene"], scene)
    out = tmp_path / "out"
    first = calibrate_scene(scene, out, CalibrationConfig(), progress=False)
    assert first.metrics is not None
    gt = json.loads((scene / "gt_transforms.json").read_text())
    gt["frames"][3]["transform_matrix"] = gt["frames"][3]["transform_matrix"][:3][:2]  # a 2-row matrix
    (scene / "gt_transforms.json").write_text(json.dumps(gt))
    broken = calibrate_scene(scene, out, CalibrationConfig(), progress=False)
    assert not broken.cached and broken.metrics is None
    (scene / "gt_transforms.json").unlink()
    gone = calibrate_scene(scene, out, CalibrationConfig(), progress=False)
    assert not gone.cached and gone.metrics is None
    assert calibrate_scene(scene, out, CalibrationConfig(), progress=False).cached
