"""Issue 12, items 4, 5, 7 and 9 at the command line: read-only scenes, bad settings and reference files are refused
(or warned about) in one line before any work; every --help is fast and never imports torch."""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from sc4dgs_ns.calib.config import CalibrationConfig, PaperConfig, SolverConfig
from sc4dgs_ns.errors import InputError, run_cli

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
CLIS = ["synth", "spe", "calibrate", "eval_cameras", "camera_path", "export"]


def _env(**extra: str) -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), OMP_NUM_THREADS="1", MPLBACKEND="Agg", **extra)


def _calibrate(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sc4dgs_ns.cli.calibrate", *args], capture_output=True, text=True,
                          timeout=300, env=_env(), **kwargs)


def _one_error_line(result: subprocess.CompletedProcess) -> str:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in result.stderr, result.stderr
    return lines[0]


@pytest.fixture
def scene(small_orbit, tmp_path) -> Path:
    out = tmp_path / "scene"
    shutil.copytree(small_orbit, out)
    return out


# --- item 4: read-only inputs ---------------------------------------------------------------------------------------


def test_read_only_scene_asks_for_output_before_any_work(small_orbit):
    """A scene folder the user cannot write: one line naming the folder and --output, before SPE runs."""
    if os.geteuid() == 0 and shutil.which("setpriv") is None:
        pytest.skip("running as root without setpriv: a read-only folder cannot be simulated")
    top = Path(tempfile.mkdtemp(prefix="sc4dgs-ro-"))
    try:
        scene = top / "scene"
        shutil.copytree(small_orbit, scene)
        for path in [top, *scene.rglob("*"), scene]:
            path.chmod(stat.S_IRUSR | stat.S_IRGRP | stat.S_IROTH | (0o111 if path.is_dir() else 0))
        command = [sys.executable, "-m", "sc4dgs_ns.cli.calibrate", "--data", str(scene)]
        if os.geteuid() == 0:  # root writes anywhere: run as nobody
            command = ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *command]
        tic = time.perf_counter()
        result = subprocess.run(command, capture_output=True, text=True, timeout=120,
                                env=_env(MPLCONFIGDIR=tempfile.mkdtemp(), HOME="/tmp"))
        line = _one_error_line(result)
        assert str(scene / "sc4dgs") in line and "cannot write" in line and "--output DIR" in line
        assert "sc4dgs-data --output-dir DIR" in line  # the ns-train spelling
        assert "Structural points" not in result.stdout and time.perf_counter() - tic < 30
        assert not (scene / "sc4dgs").exists()
    finally:
        for path in [top, *top.rglob("*")]:
            path.chmod(0o755)
        shutil.rmtree(top)


def test_output_that_is_a_file_is_refused(scene, tmp_path):
    target = tmp_path / "taken.txt"
    target.write_text("user file")
    line = _one_error_line(_calibrate("--data", str(scene), "--output", str(target)))
    assert "taken.txt: is a file, not a folder" in line and target.read_text() == "user file"


# --- item 7: settings checked before any work ----------------------------------------------------------------------


@pytest.mark.parametrize("args,option", [
    (["--config.solver.loss", "foo"], "--config.solver.loss 'foo': must be one of huber, cauchy, l2"),
    (["--config.solver.final-iterations", "-1"], "--config.solver.final-iterations -1: must be >= 1"),
    (["--config.solver.focal-factors"], "--config.solver.focal-factors (): give at least one factor"),
    (["--config.spe.points-per-frame", "0"], "points-per-frame"),
    (["--max-frames", "2"], "--max-frames 2: must be 0 (every frame) or >= 3"),
    (["--target-fps", "-5"], "--target-fps -5.0: must be 0"),
    (["--max-long-side-px", "4"], "--max-long-side-px 4: must be 0 (no resize) or >= 16"),
])
def test_bad_settings_refused_before_spe(scene, args, option):
    line = _one_error_line(_calibrate("--data", str(scene), *args))
    assert option in line
    assert not (scene / "sc4dgs").exists()  # nothing written, nothing run


def test_every_setting_group_validates():
    CalibrationConfig().validate()
    bad = [CalibrationConfig(mode="fast"), CalibrationConfig(solver=SolverConfig(focal_factors=(0.6, -1.0))),
           CalibrationConfig(solver=SolverConfig(min_inlier_share=float("nan"))),
           CalibrationConfig(solver=SolverConfig(motion="sideways")),
           CalibrationConfig(solver=SolverConfig(parallax_warning_fraction=2.0)),
           CalibrationConfig(solver=SolverConfig(extra_starts_below_share=2.0)),
           CalibrationConfig(solver=SolverConfig(extra_translating_starts=-1)),
           CalibrationConfig(solver=SolverConfig(min_loss_scale_px=2.0, loss_scale_px=1.0)),
           CalibrationConfig(paper=PaperConfig(iterations=0)), CalibrationConfig(paper=PaperConfig(lr_focal=-1.0)),
           CalibrationConfig(min_points_per_frame=0)]
    for config in bad:
        with pytest.raises(InputError, match=r"^--config\."):
            config.validate()


# --- items 5 and 7: reference files and sc4dgs-eval-cameras --------------------------------------------------------


def _transforms(tmp_path: Path, name: str, edit) -> Path:
    """A 4-frame transforms.json (camera moving along x), changed by ``edit(data)``."""
    frames = []
    for i in range(4):
        c2w = np.eye(4)
        c2w[:3, 3] = [0.1 * i, 0.0, 1.0]
        frames.append({"file_path": f"images/{i:05d}.png", "time": i / 3, "transform_matrix": c2w.tolist()})
    data = {"fl_x": 100.0, "fl_y": 100.0, "cx": 48.0, "cy": 36.0, "w": 96, "h": 72, "frames": frames}
    edit(data)
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps(data))
    return path


BAD_REFERENCES = {
    "nan": lambda d: d["frames"][1]["transform_matrix"][0].__setitem__(3, float("nan")),
    "zero": lambda d: d["frames"][2].__setitem__("transform_matrix", np.zeros((4, 4)).tolist()),
    "string": lambda d: d["frames"][0].__setitem__("transform_matrix", "identity"),
    "three_rows_ragged": lambda d: d["frames"][3].__setitem__("transform_matrix", np.eye(4)[:3, :3].tolist()),
    "focal_zero": lambda d: d.__setitem__("fl_x", 0),
    "focal_string": lambda d: d.__setitem__("fl_y", "wide"),
    "not_json": None,
}


@pytest.mark.parametrize("kind", sorted(BAD_REFERENCES))
def test_eval_cameras_refuses_bad_matrices_in_one_line(tmp_path, capsys, kind):
    from sc4dgs_ns.cli.eval_cameras import EvalCamerasArgs
    from sc4dgs_ns.cli.eval_cameras import main as eval_main

    good = _transforms(tmp_path, "good", lambda d: None)
    if BAD_REFERENCES[kind] is None:
        bad = tmp_path / "bad.json"
        bad.write_bytes(b"\xff\xfe{ not json")
    else:
        bad = _transforms(tmp_path, "bad", BAD_REFERENCES[kind])
    assert eval_main(EvalCamerasArgs(pred=good, ref=good))["ate"] < 1e-9
    with pytest.raises(SystemExit) as stop:
        run_cli(eval_main, EvalCamerasArgs(pred=good, ref=bad))
    err = capsys.readouterr().err.strip().splitlines()
    assert stop.value.code == 2 and len(err) == 1 and err[0].startswith(f"error: {bad}")


def test_malformed_reference_is_a_warning_not_a_failure(scene):
    """Item 5: a malformed gt_transforms.json (a 3x3 matrix) no longer aborts the calibration: one warning line,
    no metrics, the calibration is written."""
    gt = json.loads((scene / "gt_transforms.json").read_text())
    gt["frames"][3]["transform_matrix"] = np.eye(3).tolist()
    (scene / "gt_transforms.json").write_text(json.dumps(gt))
    result = _calibrate("--data", str(scene))
    assert result.returncode == 0, result.stderr
    warnings = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(warnings) == 1 and warnings[0].startswith("warning: ") and "gt_transforms.json" in warnings[0]
    assert "vs reference" not in result.stdout and (scene / "sc4dgs" / "transforms.json").is_file()
    assert json.loads((scene / "sc4dgs" / "calibration.json").read_text())["metrics_vs_reference"] is None


# --- item 9: fast --help, no torch ----------------------------------------------------------------------------------


@pytest.mark.parametrize("cli", CLIS)
def test_help_is_fast_and_imports_no_torch(cli):
    """Every sc4dgs-* --help answers within 2 s (1 s target; margin for a loaded 2-core machine), and importing
    the CLI module loads neither torch nor nerfstudio."""
    probe = subprocess.run([sys.executable, "-c", f"import sys, sc4dgs_ns.cli.{cli}; "
                            "print(sorted(m for m in ('torch', 'nerfstudio', 'matplotlib') if m in sys.modules))"],
                           capture_output=True, text=True, timeout=60, env=_env())
    assert probe.returncode == 0 and probe.stdout.strip() == "[]", probe.stdout + probe.stderr
    script = BIN / f"sc4dgs-{cli.replace('_', '-')}"
    command = [str(script)] if script.is_file() else [sys.executable, "-m", f"sc4dgs_ns.cli.{cli}"]
    best = float("inf")
    for _ in range(2):  # the best of two: the first may pay for a cold file cache
        tic = time.perf_counter()
        result = subprocess.run([*command, "--help"], capture_output=True, text=True, timeout=60, env=_env())
        best = min(best, time.perf_counter() - tic)
        assert result.returncode == 0 and "usage" in result.stdout.lower(), result.stderr
    assert best < 2.0, f"sc4dgs-{cli} --help took {best:.2f} s"
