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


def _dataset_masks(outputs) -> list[np.ndarray]:
    """The motion mask ``[H, W]`` bool in each image's batch, as the sc4dgs datamanager gives it to the model."""
    from sc4dgs_ns.ns.datamanager import Sc4dgsDataset

    dataset = Sc4dgsDataset(outputs)
    batches = [dataset.get_data(i, image_type="uint8") for i in range(len(dataset))]
    assert all(b["motion_mask"].shape == (*b["image"].shape[:2], 1) for b in batches)
    return [b["motion_mask"][..., 0].numpy() for b in batches]


def _read_masks(paths: list[Path]) -> list[np.ndarray]:
    from sc4dgs_ns.frames import read_mask

    return [read_mask(p) for p in paths]


def test_metadata_holds_the_seed_points_and_the_motion_masks(tiny_scene):
    train = _outputs(tiny_scene, "train")
    assert set(train.metadata) == {"points3D_xyz", "points3D_rgb", "motion_mask_filenames"}
    assert train.mask_filenames is None  # the scene's motion masks are not nerfstudio loss masks
    files = train.metadata["motion_mask_filenames"]
    assert files == [tiny_scene / "masks" / p.name for p in train.image_filenames]
    masks = _dataset_masks(train)
    assert all(np.array_equal(m, r) for m, r in zip(masks, _read_masks(files)))
    assert all(0 < m.mean() < 0.5 for m in masks)  # the moving ellipsoid, not an empty or full mask


def test_no_masks_no_motion_mask_key(tiny_scene, tmp_path):
    import shutil

    scene = tmp_path / "scene"
    shutil.copytree(tiny_scene, scene, ignore=shutil.ignore_patterns("masks"))
    train = _outputs(scene, "train")
    assert set(train.metadata) == {"points3D_xyz", "points3D_rgb"}
    from sc4dgs_ns.ns.datamanager import Sc4dgsDataset

    assert "motion_mask" not in Sc4dgsDataset(train).get_data(0)


def test_converted_frames_keep_their_masks(tiny_scene, tmp_path):
    """16-bit frames are read through 8-bit copies in <output>/frames/: their masks still reach training."""
    import shutil

    import cv2

    scene = tmp_path / "scene"
    shutil.copytree(tiny_scene, scene)
    for path in sorted((scene / "images").glob("*.png")):
        grey = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE).astype(np.uint16) * 257
        cv2.imwrite(str(path), grey)  # 16-bit grey PNG
    train = _outputs(scene, "train", output_dir=tmp_path / "out")
    assert all(p.parent == tmp_path / "out" / "frames" for p in train.image_filenames)
    assert train.metadata["motion_mask_filenames"] == [scene / "masks" / p.name for p in train.image_filenames]


def test_calibration_masks_folder_is_used_when_the_scene_has_none(tiny_scene, tmp_path):
    """Masks the calibration wrote into <output>/masks/ (estimated ones) reach training, unless calibration.json
    says it used none."""
    import json
    import shutil

    from sc4dgs_ns.ns.dataparser import motion_mask_files

    scene = tmp_path / "scene"
    shutil.copytree(tiny_scene, scene, ignore=shutil.ignore_patterns("masks"))
    output = tmp_path / "out"
    shutil.copytree(tiny_scene / "masks", output / "masks")
    images = sorted((scene / "images").glob("*.png"))
    assert motion_mask_files(images, None, [], output) == [output / "masks" / p.name for p in images]
    (output / "calibration.json").write_text(json.dumps({"masks": {"source": "none", "dir": "masks"}}))
    assert motion_mask_files(images, None, [], output) is None
    (output / "calibration.json").write_text(json.dumps({"masks": {"source": "estimated", "dir": "masks"}}))
    assert motion_mask_files(images, None, [], output) == [output / "masks" / p.name for p in images]
    (output / "masks" / images[3].name).unlink()
    assert motion_mask_files(images, None, [], output) is None  # every frame needs one
    train = _outputs(scene, "train", output_dir=output)
    assert "motion_mask_filenames" not in train.metadata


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


def test_video_input_is_decoded_calibrated_and_keeps_its_masks(calib_scene, tmp_path):
    """A video with one mask per video frame, decoded at 12 of its 16 frames: the calibration and the training
    see the kept frames, each with the mask of its own video frame."""
    import shutil

    import cv2

    from sc4dgs_ns.frames import read_mask

    images = sorted((calib_scene / "images").glob("*.png"), key=lambda p: p.name)
    video = tmp_path / "phone" / "clip.avi"
    video.parent.mkdir()
    first = cv2.imread(str(images[0]))
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (first.shape[1], first.shape[0]))
    for path in images:
        writer.write(cv2.imread(str(path)))
    writer.release()
    shutil.copytree(calib_scene / "masks", video.parent / "masks")
    config = Sc4dgsDataParserConfig(data=video, min_seed_points=0, max_frames=12)
    parser = config.setup()
    train, val = parser.get_dataparser_outputs("train"), parser.get_dataparser_outputs("val")
    kept = np.rint(np.linspace(0, 15, 12)).astype(int)  # evenly over the clip
    assert [p.stem for p in train.image_filenames] == [f"{i:05d}" for i in kept[0::2]]
    assert all(p.parent == video.parent / "sc4dgs" / "frames" for p in train.image_filenames)
    np.testing.assert_allclose(val.cameras.times.squeeze(-1).numpy(), kept[1::2] / 15, atol=1e-6)
    given = sorted((video.parent / "masks").glob("*.png"), key=lambda p: p.name)
    assert val.metadata["motion_mask_filenames"] == [given[i] for i in kept[1::2]]
    for mask, index in zip(_dataset_masks(val), kept[1::2]):
        np.testing.assert_array_equal(mask, read_mask(given[index]))
