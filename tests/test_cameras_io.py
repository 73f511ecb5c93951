"""transforms.json round trip and errors (sc4dgs_ns.cameras_io)."""

import json

import numpy as np
import pytest

from sc4dgs_ns import geometry as g
from sc4dgs_ns.cameras_io import CameraSet, read_transforms_json, write_transforms_json
from sc4dgs_ns.errors import InputError


def _cameras(n=5, shared=True):
    rng = np.random.default_rng(0)
    w2c = g.make_w2c(g.quat_to_rotmat(rng.normal(size=(n, 4))), rng.normal(size=(n, 3)))
    f = np.full(n, 250.0) if shared else np.linspace(240, 260, n)
    return CameraSet(w2c=w2c, fx=f, fy=f, cx=np.full(n, 160.0), cy=np.full(n, 120.0), width=320, height=240,
                     file_paths=[f"images/{i:05d}.png" for i in range(n)], times=g.normalised_times(n))


@pytest.mark.parametrize("shared", [True, False])
def test_round_trip(tmp_path, shared):
    cams = _cameras(shared=shared)
    path = write_transforms_json(tmp_path / "transforms.json", cams)
    data = json.loads(path.read_text())
    assert ("fl_x" in data) == shared
    # file holds OpenGL c2w
    np.testing.assert_allclose(data["frames"][2]["transform_matrix"], g.opencv_w2c_to_opengl_c2w(cams.w2c[2]))
    back = read_transforms_json(path)
    np.testing.assert_allclose(back.w2c, cams.w2c, atol=1e-12)
    np.testing.assert_allclose(back.fx, cams.fx)
    np.testing.assert_allclose(back.times, cams.times)
    assert back.file_paths == cams.file_paths and (back.width, back.height) == (320, 240)
    assert not list(tmp_path.glob(".*")), "atomic write left a temporary file"


def test_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="missing.json"):
        read_transforms_json(tmp_path / "missing.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="bad.json"):
        read_transforms_json(bad)


def test_colmap_model_round_trip(tmp_path):
    from sc4dgs_ns.calib.export import write_colmap_model
    from sc4dgs_ns.calib.optimise import Observations
    from sc4dgs_ns.cameras_io import read_colmap_model

    cams = _cameras(n=4)
    names = ["c.png", "a.png", "d.png", "b.png"]  # read back in name order
    points = np.random.default_rng(1).normal(size=(3, 3))  # [P, 3]
    uv, _ = g.project_points(points[None], cams.w2c, cams.K())  # [N, P, 2]
    obs = Observations(frame=np.repeat(np.arange(4), 3), point=np.tile(np.arange(3), 4), uv=uv.reshape(-1, 2),
                       num_frames=4, num_points=3)
    colors = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255]], np.uint8)
    write_colmap_model(tmp_path / "sparse", cams, names, obs, np.ones(12, bool), points, np.ones(3, bool), colors)
    back, xyz, rgb = read_colmap_model(tmp_path / "sparse")
    order = np.argsort(names)
    assert back.file_paths == sorted(names)
    np.testing.assert_allclose(back.w2c, cams.w2c[order], atol=1e-9)
    np.testing.assert_allclose(back.K(), cams.K()[order])
    np.testing.assert_array_equal(back.times, g.normalised_times(4))
    by_x = np.argsort(xyz[:, 0])  # COLMAP keeps its own point order
    np.testing.assert_allclose(xyz[by_x], points[np.argsort(points[:, 0])], atol=1e-6)
    np.testing.assert_array_equal(rgb[by_x], colors[np.argsort(points[:, 0])])
    assert xyz.dtype == np.float32 and rgb.dtype == np.uint8
    with pytest.raises(InputError, match="not a COLMAP model"):
        read_colmap_model(tmp_path)
