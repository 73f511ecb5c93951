"""Atomic writes leave the old file or the new one, never a torn one (sc4dgs_ns.io_utils)."""

import pytest

from sc4dgs_ns.io_utils import atomic_dir, atomic_path, write_text_atomic


def test_interrupted_write_keeps_old_file(tmp_path):
    target = write_text_atomic(tmp_path / "a.txt", "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_atomic_dir_replaces_whole_folder(tmp_path):
    target = tmp_path / "scene"
    with atomic_dir(target) as tmp:
        (tmp / "x").write_text("1")
    with pytest.raises(RuntimeError):
        with atomic_dir(target) as tmp:
            (tmp / "y").write_text("2")
            raise RuntimeError("interrupted")
    assert sorted(p.name for p in target.iterdir()) == ["x"]
    with atomic_dir(target) as tmp:
        (tmp / "y").write_text("2")
    assert sorted(p.name for p in target.iterdir()) == ["y"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene"]


def test_outputs_get_umask_permissions(tmp_path):
    import os

    mask = os.umask(0o022)
    try:
        target = write_text_atomic(tmp_path / "b.txt", "x")
        with atomic_dir(tmp_path / "d") as tmp:
            (tmp / "f").write_text("y")
    finally:
        os.umask(mask)
    assert target.stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "d").stat().st_mode & 0o777 == 0o755


def test_atomic_dir_keeps_the_old_folder_when_the_swap_fails(tmp_path, monkeypatch):
    import os

    target = tmp_path / "model"
    target.mkdir()
    (target / "old.bin").write_text("old")
    real_replace = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:  # the new folder's rename, after the old one was moved aside
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(OSError):
        with atomic_dir(target) as tmp:
            (tmp / "new.bin").write_text("new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]
    assert (target / "old.bin").read_text() == "old"


def test_output_lock_refuses_a_second_run(tmp_path):
    from sc4dgs_ns.errors import InputError
    from sc4dgs_ns.io_utils import output_lock

    with output_lock(tmp_path):
        with pytest.raises(InputError, match="another sc4dgs run is writing there"):
            with output_lock(tmp_path):
                pass
    with output_lock(tmp_path):  # released on exit
        pass


def test_remove_stale_temps_removes_only_ours(tmp_path):
    from sc4dgs_ns.io_utils import remove_stale_temps

    (tmp_path / ".trajectory.png.k2j3.png").write_bytes(b"x")
    (tmp_path / ".frames.old.abc").mkdir()
    (tmp_path / ".hidden").write_text("user")
    (tmp_path / "trajectory.png").write_bytes(b"kept")
    removed = remove_stale_temps(tmp_path, ["trajectory.png", "frames"])
    assert sorted(p.name for p in removed) == [".frames.old.abc", ".trajectory.png.k2j3.png"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hidden", "trajectory.png"]


def test_ensure_writable_dir(tmp_path):
    from sc4dgs_ns.errors import InputError
    from sc4dgs_ns.io_utils import ensure_writable_dir

    assert ensure_writable_dir(tmp_path / "a" / "b").is_dir()
    assert list((tmp_path / "a" / "b").iterdir()) == []  # the probe file is gone
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match=r"file: is a file, not a folder; give another output folder"):
        ensure_writable_dir(tmp_path / "file")
