"""sc4dgs-data DataParser: splits, times, pose normalisation and its inverse, seed points, input errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sc4dgs_ns.cameras_io import read_transforms_json
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.geometry import opencv_w2c_to_opengl_c2w, opengl_c2w_to_opencv_w2c, project_points
from sc4dgs_ns.ns.dataparser import Sc4dgsDataParserConfig


def _outputs(scene: Path, split: str, **overrides):
    config = Sc4dgsDataParserConfig(data=scene, use_reference_cameras=True, min_seed_points=500, **overrides)
    return config.setup().get_dataparser_outputs(split)


def test_even_frames_train_odd_frames_evaluate(tiny_scene):
    gt = read_transforms_json(tiny_scene / "gt_transforms.json")
    train, val = _outputs(tiny_scene, "train"), _outputs(tiny_scene, "val")
    assert [p.name for p in train.image_filenames] == [Path(p).name for p in gt.file_paths[0::2]]
    assert [p.name for p in val.image_filenames] == [Path(p).name for p in gt.file_paths[1::2]]
    assert np.allclose(train.cameras.times.squeeze(-1).numpy(), gt.times[0::2])
    assert np.allclose(val.cameras.times.squeeze(-1).numpy(), gt.times[1::2])
    assert torch.equal(train.dataparser_transform, val.dataparser_transform)
    assert train.dataparser_scale == val.dataparser_scale
    assert torch.allclose(train.cameras.fx.squeeze(-1), torch.tensor(gt.fx[0::2], dtype=torch.float32))
    everything = _outputs(tiny_scene, "val", eval_mode="all")
    assert len(everything.image_filenames) == len(gt)


def test_poses_are_normalised_and_map_back(tiny_scene):
    gt = read_transforms_json(tiny_scene / "gt_transforms.json")
    train = _outputs(tiny_scene, "train")
    c2w = train.cameras.camera_to_worlds  # [M, 3, 4]
    assert c2w[:, :3, 3].abs().max() <= 1.0 + 1e-5
    original = train.transform_poses_to_original_space(c2w, camera_convention="opengl")
    expected = opencv_w2c_to_opengl_c2w(gt.w2c[0::2])[:, :3, :4]
    assert np.allclose(original.numpy(), expected, atol=1e-4)


def test_random_seed_points_lie_in_front_of_the_cameras(tiny_scene):
    train = _outputs(tiny_scene, "train")
    xyz = train.metadata["points3D_xyz"]  # [P, 3]
    rgb = train.metadata["points3D_rgb"]
    assert xyz.shape == (500, 3) and rgb.dtype == torch.uint8 and rgb.shape == (500, 3)
    c2w = np.tile(np.eye(4), (len(train.cameras), 1, 1))
    c2w[:, :3, :4] = train.cameras.camera_to_worlds.numpy()
    w2c = opengl_c2w_to_opencv_w2c(c2w)
    K = train.cameras.get_intrinsics_matrices().double().numpy()
    uv, depth = project_points(xyz.double().numpy()[None], w2c, K)  # [M, P, 2], [M, P]
    seen = (depth > 0) & (uv[..., 0] >= 0) & (uv[..., 0] <= 64) & (uv[..., 1] >= 0) & (uv[..., 1] <= 48)
    assert seen.any(axis=0).all()  # every seed point lies on some training camera's image
    again = _outputs(tiny_scene, "train")
    assert torch.equal(again.metadata["points3D_xyz"], xyz)  # seeded


def test_metadata_holds_the_seed_points_only(tiny_scene):
    train = _outputs(tiny_scene, "train")
    assert set(train.metadata) == {"points3D_xyz", "points3D_rgb"}  # what splatfacto reads
    assert train.mask_filenames is None  # the scene's motion masks are not nerfstudio loss masks


def test_missing_data_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="--data"):
        _outputs(tmp_path / "nope", "train")
    with pytest.raises(InputError, match="gt_transforms.json"):
        _outputs(tmp_path, "train")


def test_self_calibrated_cameras_and_structural_seed_points(calib_scene):
    from sc4dgs_ns.calib.config import PLY_FILE
    from sc4dgs_ns.ns.dataparser import read_ply_points

    config = Sc4dgsDataParserConfig(data=calib_scene, min_seed_points=300)
    train, val = config.setup().get_dataparser_outputs("train"), config.setup().get_dataparser_outputs("val")
    gt = read_transforms_json(calib_scene / "gt_transforms.json")
    assert len(train.cameras) == 8 and len(val.cameras) == 8
    assert np.allclose(train.cameras.times.squeeze(-1).numpy(), gt.times[0::2], atol=1e-6)
    calibrated = read_transforms_json(calib_scene / "sc4dgs" / "transforms.json")
    assert np.allclose(train.cameras.fx.squeeze(-1).numpy(), calibrated.fx[0::2], rtol=1e-6)
    assert abs(float(train.cameras.fx[0]) / gt.fx[0] - 1) < 0.5  # the self-calibrated focal, not a default
    assert train.cameras.camera_to_worlds[:, :3, 3].abs().max() <= 1.0 + 1e-5
    # the structural points come first, in the normalised world; random ray points top them up
    structural, _ = read_ply_points(calib_scene / "sc4dgs" / PLY_FILE)
    xyz = train.metadata["points3D_xyz"]
    assert len(xyz) == max(300, len(structural))
    t = train.dataparser_transform
    expected = (torch.from_numpy(structural) @ t[:3, :3].T + t[:3, 3]) * train.dataparser_scale
    assert torch.allclose(xyz[: len(structural)], expected, atol=1e-4)


def test_colmap_reference_cameras_match_the_transforms(calib_scene):
    from sc4dgs_ns.calib.config import COLMAP_DIR

    base = Sc4dgsDataParserConfig(data=calib_scene, min_seed_points=0).setup().get_dataparser_outputs("train")
    colmap = Sc4dgsDataParserConfig(data=calib_scene, use_reference_cameras=True, min_seed_points=0,
                                    reference_cameras=calib_scene / "sc4dgs" / COLMAP_DIR
                                    ).setup().get_dataparser_outputs("train")
    assert [p.name for p in colmap.image_filenames] == [p.name for p in base.image_filenames]
    assert torch.allclose(colmap.cameras.camera_to_worlds, base.cameras.camera_to_worlds, atol=1e-3)
    assert torch.allclose(colmap.cameras.fx, base.cameras.fx, rtol=1e-4)
