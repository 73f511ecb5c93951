"""calib/export.py on a machine without pycolmap (the GPU machines): the COLMAP export is skipped, nothing else."""

from __future__ import annotations

import sys

from sc4dgs_ns.calib.export import write_colmap_model


def test_colmap_export_is_skipped_without_pycolmap(tmp_path, monkeypatch, caplog):
    monkeypatch.setitem(sys.modules, "pycolmap", None)  # makes `import pycolmap` raise ImportError
    folder = tmp_path / "sparse" / "0"
    assert write_colmap_model(folder, None, [], None, None, None, None) is None
    assert not folder.exists()
    assert "pycolmap is not installed" in caplog.text


def test_calibration_without_pycolmap_writes_everything_else_and_caches(small_orbit, tmp_path, monkeypatch):
    from sc4dgs_ns.calib.config import COLMAP_DIR, TRANSFORMS_FILE
    from sc4dgs_ns.calib.pipeline import calibrate_scene

    monkeypatch.setitem(sys.modules, "pycolmap", None)
    first = calibrate_scene(small_orbit, tmp_path / "out")
    assert (tmp_path / "out" / TRANSFORMS_FILE).is_file() and not (tmp_path / "out" / COLMAP_DIR).exists()
    again = calibrate_scene(small_orbit, tmp_path / "out")
    assert not first.cached and again.cached
