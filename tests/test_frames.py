"""Tests for sc4dgs_ns/frames.py: every input layout on tiny generated fixtures, every input error, real DAVIS."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.frames import VideoOptions, decode_video, default_output_dir, load_frames, select_frame_indices
from sc4dgs_ns.geometry import normalised_times

W, H, N = 32, 24, 5


def make_rgb(n: int = N, width: int = W, height: int = H, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, size=(n, height, width, 3), dtype=np.uint8)  # [N, H, W, 3]


def make_masks(n: int = N, width: int = W, height: int = H) -> np.ndarray:
    masks = np.zeros((n, height, width), dtype=bool)  # [N, H, W]
    for i in range(n):
        masks[i, 2 + i: 8 + i, 3: 10 + i] = True
    return masks


def write_pngs(folder: Path, rgb: np.ndarray, names: list[str] | None = None, ext: str = ".png") -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    names = names or [f"{i:05d}" for i in range(len(rgb))]
    paths = []
    for name, img in zip(names, rgb):
        path = folder / f"{name}{ext}"
        cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        paths.append(path)
    return paths


def write_masks(folder: Path, masks: np.ndarray, names: list[str] | None = None, palette: bool = False) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    names = names or [f"{i:05d}" for i in range(len(masks))]
    for name, mask in zip(names, masks):
        if palette:  # DAVIS style: palette index 1 (colour red) = object; index 0 maps to a non-black colour
            img = Image.fromarray(mask.astype(np.uint8), mode="P")
            img.putpalette([40, 40, 40, 128, 0, 0] + [0] * (256 * 3 - 6))
            img.save(folder / f"{name}.png")
        else:
            cv2.imwrite(str(folder / f"{name}.png"), mask.astype(np.uint8) * 255)


def write_video(path: Path, rgb: np.ndarray, fourcc: str) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), 10, (rgb.shape[2], rgb.shape[1]))
    assert writer.isOpened()
    for img in rgb:
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    writer.release()


def smooth_rgb(n: int = N, width: int = 64, height: int = 48) -> np.ndarray:
    """Smooth frames (lossy codecs keep them close to the original)."""
    v, u = np.mgrid[0:height, 0:width]
    frames = [np.stack([(u * 4 + 10 * i) % 256, (v * 5) % 256, np.full_like(u, 40 * i)], -1) for i in range(n)]
    return np.asarray(frames, dtype=np.uint8)


# --- layouts -------------------------------------------------------------------------------------------------------


def test_image_folder_with_masks(tmp_path: Path) -> None:
    rgb, masks = make_rgb(), make_masks()
    names = [f"frame_{i:03d}" for i in range(N)]
    write_pngs(tmp_path / "images", rgb[::-1], names[::-1])  # written out of order: loading sorts by name
    write_masks(tmp_path / "masks", masks[::-1], names[::-1])
    (tmp_path / "gt_transforms.json").write_text("{}")
    frames = load_frames(tmp_path)
    assert len(frames) == N and (frames.width, frames.height) == (W, H)
    assert frames.names == names
    np.testing.assert_array_equal(frames.rgb, rgb[::-1][::-1])
    np.testing.assert_array_equal(frames.masks, masks)
    np.testing.assert_allclose(frames.times, normalised_times(N))
    assert frames.times.dtype == np.float32
    assert [p.name for p in frames.image_paths] == [f"{n}.png" for n in names]
    assert frames.reference_cameras == tmp_path / "gt_transforms.json"
    assert frames.source == tmp_path


def test_image_folder_jpg_without_masks(tmp_path: Path) -> None:
    rgb = smooth_rgb()
    write_pngs(tmp_path / "images", rgb, ext=".jpg")
    frames = load_frames(tmp_path)
    assert frames.masks is None and frames.reference_cameras is None
    assert frames.rgb.shape == rgb.shape and frames.rgb.dtype == np.uint8
    assert np.abs(frames.rgb.astype(int) - rgb).mean() < 4  # jpeg is lossy, colours must stay (RGB, not BGR)


@pytest.mark.parametrize("fourcc,ext", [("mp4v", ".mp4"), ("MJPG", ".avi")])
def test_video_file_decodes_once_to_cache(tmp_path: Path, fourcc: str, ext: str) -> None:
    rgb = smooth_rgb()
    video = tmp_path / f"clip{ext}"
    write_video(video, rgb, fourcc)
    write_masks(tmp_path / "masks", make_masks(width=64, height=48))
    frames = load_frames(video)
    assert len(frames) == N and frames.rgb.shape == rgb.shape
    assert np.abs(frames.rgb.astype(int) - rgb).mean() < 8
    assert frames.masks is not None and frames.masks.shape == (N, 48, 64)
    cache = tmp_path / "sc4dgs" / "frames"
    assert all(p.parent == cache and p.is_file() for p in frames.image_paths)
    assert frames.source == video
    first_write = [p.stat().st_mtime_ns for p in frames.image_paths]
    again = load_frames(tmp_path)  # the folder holding the one video; reuses the cache
    assert [p.stat().st_mtime_ns for p in again.image_paths] == first_write
    np.testing.assert_array_equal(again.rgb, frames.rgb)
    frames.image_paths[2].unlink()  # an incomplete cache is decoded again
    assert len(load_frames(video)) == N and frames.image_paths[2].is_file()


def test_video_custom_cache_dir(tmp_path: Path) -> None:
    video = tmp_path / "in" / "clip.avi"
    video.parent.mkdir()
    write_video(video, smooth_rgb(), "MJPG")
    frames = load_frames(video, cache_dir=tmp_path / "cache")
    assert frames.image_paths[0] == tmp_path / "cache" / "frames" / "00000.png"
    assert frames.names[0] == "00000"
    assert sorted(p.name for p in video.parent.iterdir()) == ["clip.avi"]  # nothing written beside the input


def _davis(root: Path, sequences: list[str]) -> tuple[np.ndarray, np.ndarray]:
    rgb, masks = make_rgb(), make_masks()
    for seq in sequences:
        write_pngs(root / "JPEGImages" / "480p" / seq, rgb, ext=".jpg")
        write_masks(root / "Annotations" / "480p" / seq, masks, palette=True)
    return rgb, masks


def test_davis_root_and_sequence_folder(tmp_path: Path) -> None:
    _, masks = _davis(tmp_path, ["bmx"])
    from_root = load_frames(tmp_path)
    from_seq = load_frames(tmp_path / "JPEGImages" / "480p" / "bmx")
    for frames in (from_root, from_seq):
        assert len(frames) == N
        np.testing.assert_array_equal(frames.masks, masks)  # palette index, not colour (index 0 is grey here)
    np.testing.assert_array_equal(from_root.rgb, from_seq.rgb)


def test_davis_root_with_several_sequences(tmp_path: Path) -> None:
    _davis(tmp_path, ["a", "b"])
    with pytest.raises(InputError, match="2 sequences"):
        load_frames(tmp_path)
    assert len(load_frames(tmp_path / "JPEGImages" / "480p" / "b")) == N


def _nerfies(root: Path, ids: list[str], scales=(1, 2), warp_ids=None) -> np.ndarray:
    rgb = make_rgb(len(ids), 32, 24)
    for s in scales:
        small = np.stack([cv2.resize(img, (32 // s, 24 // s), interpolation=cv2.INTER_AREA) for img in rgb])
        write_pngs(root / "rgb" / f"{s}x", small, ids)
    (root / "dataset.json").write_text(json.dumps({"count": len(ids), "ids": ids, "train_ids": ids[::2],
                                                   "val_ids": ids[1::2]}))
    if warp_ids is not None:
        (root / "metadata.json").write_text(json.dumps(
            {i: {"warp_id": w, "appearance_id": w, "camera_id": 0} for i, w in zip(ids, warp_ids)}))
    (root / "camera").mkdir()
    for i in ids:
        (root / "camera" / f"{i}.json").write_text("{}")
    return rgb


def test_nerfies_highest_resolution_and_metadata_times(tmp_path: Path) -> None:
    ids = ["c", "a", "d", "b"]
    rgb = _nerfies(tmp_path, ids, warp_ids=[10, 0, 40, 20])
    frames = load_frames(tmp_path)
    assert (frames.width, frames.height) == (32, 24)
    assert frames.names == ["a", "c", "b", "d"]  # time order
    np.testing.assert_allclose(frames.times, [0.0, 0.25, 0.5, 1.0])
    np.testing.assert_array_equal(frames.rgb[0], rgb[1])
    assert frames.reference_cameras == tmp_path / "camera"
    assert frames.masks is None
    half = load_frames(tmp_path, nerfies_scale=2)
    assert (half.width, half.height) == (16, 12)
    with pytest.raises(InputError, match="nerfies_scale=4"):
        load_frames(tmp_path, nerfies_scale=4)


def test_nerfies_without_metadata_keeps_dataset_order(tmp_path: Path) -> None:
    ids = ["z", "y", "x"]
    _nerfies(tmp_path, ids, scales=(2,))
    (tmp_path / "masks" / "2x").mkdir(parents=True)
    write_masks(tmp_path / "masks" / "2x", make_masks(3, 16, 12), ids)
    frames = load_frames(tmp_path)
    assert frames.names == ids
    np.testing.assert_allclose(frames.times, normalised_times(3))
    assert frames.masks is not None and frames.masks.shape == (3, 12, 16)


def test_default_output_dir(tmp_path: Path) -> None:
    video = tmp_path / "v.avi"
    write_video(video, smooth_rgb(), "MJPG")
    assert default_output_dir(video) == tmp_path / "sc4dgs"
    assert default_output_dir(tmp_path) == tmp_path / "sc4dgs"


# --- errors --------------------------------------------------------------------------------------------------------


def test_missing_and_empty(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        load_frames(tmp_path / "nope")
    (tmp_path / "images").mkdir()
    with pytest.raises(InputError, match=r"images: no png/jpg"):
        load_frames(tmp_path)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no images/ folder"):
        load_frames(empty)
    text = tmp_path / "notes.txt"
    text.write_text("x")
    with pytest.raises(InputError, match="notes.txt: not a video"):
        load_frames(text)


def test_corrupt_image_is_named(tmp_path: Path) -> None:
    write_pngs(tmp_path / "images", make_rgb())
    (tmp_path / "images" / "00002.png").write_bytes(b"not a png")
    with pytest.raises(InputError, match=r"00002\.png: unreadable"):
        load_frames(tmp_path)


def test_mixed_sizes_name_first_offender(tmp_path: Path) -> None:
    write_pngs(tmp_path / "images", make_rgb())
    write_pngs(tmp_path / "images", make_rgb(1, W + 2, H), ["00003"])
    with pytest.raises(InputError, match=r"00003\.png: size 34x24 differs"):
        load_frames(tmp_path)


def test_mask_count_and_size(tmp_path: Path) -> None:
    write_pngs(tmp_path / "images", make_rgb())
    write_masks(tmp_path / "masks", make_masks()[:3])
    with pytest.raises(InputError, match=r"00003\.png: mask missing"):
        load_frames(tmp_path)
    write_masks(tmp_path / "masks", make_masks()[3:], ["00003", "00004"])
    write_masks(tmp_path / "masks", make_masks()[:1], ["zzz"])
    with pytest.raises(InputError, match=r"zzz\.png: mask without a frame"):
        load_frames(tmp_path)
    (tmp_path / "masks" / "zzz.png").unlink()
    write_masks(tmp_path / "masks", make_masks(1, W, H + 1), ["00001"])
    with pytest.raises(InputError, match=r"00001\.png: mask size 32x25"):
        load_frames(tmp_path)
    (tmp_path / "masks" / "00001.png").write_bytes(b"junk")
    with pytest.raises(InputError, match=r"00001\.png: unreadable or corrupt mask"):
        load_frames(tmp_path)


def test_video_mask_count(tmp_path: Path) -> None:
    write_video(tmp_path / "clip.avi", smooth_rgb(), "MJPG")
    write_masks(tmp_path / "masks", make_masks(N + 1, 64, 48))
    with pytest.raises(InputError, match=r"00005\.png: 6 masks for 5 video frames"):
        load_frames(tmp_path)


def test_too_few_frames(tmp_path: Path) -> None:
    write_pngs(tmp_path / "images", make_rgb(2))
    with pytest.raises(InputError, match="only 2 frame"):
        load_frames(tmp_path)


def test_several_videos(tmp_path: Path) -> None:
    for name in ("a.avi", "b.mp4"):
        write_video(tmp_path / name, smooth_rgb(), "MJPG")
    with pytest.raises(InputError, match="holds 2 videos"):
        load_frames(tmp_path)


def test_corrupt_video(tmp_path: Path) -> None:
    (tmp_path / "clip.mp4").write_bytes(b"\x00" * 100)
    with pytest.raises(InputError, match="clip.mp4"):
        load_frames(tmp_path / "clip.mp4")


# --- real data -----------------------------------------------------------------------------------------------------


def test_real_davis_clip(shared_data: Path) -> None:
    frames = load_frames(shared_data / "davis-bmx-trees")
    assert len(frames) == 80 and (frames.width, frames.height) == (432, 240)
    assert frames.masks is not None
    coverage = frames.masks.mean(axis=(1, 2))  # [N]
    assert (coverage > 0.001).all() and (coverage < 0.2).all()  # the rider covers 0.3-4 %
    assert frames.names[0] == "00000" and frames.times[-1] == 1.0


# --- issue 12: one reading of every input, or a refusal ------------------------------------------------------------


def _nerfstudio_pixels(paths: list[Path]) -> np.ndarray:
    """The frames as nerfstudio's training loader decodes them (InputDataset.get_numpy_image)."""
    import torch
    from nerfstudio.cameras.cameras import Cameras
    from nerfstudio.data.dataparsers.base_dataparser import DataparserOutputs
    from nerfstudio.data.datasets.base_dataset import InputDataset
    from nerfstudio.data.scene_box import SceneBox

    n = len(paths)
    cameras = Cameras(camera_to_worlds=torch.eye(4)[:3].repeat(n, 1, 1), fx=10.0, fy=10.0, cx=W / 2, cy=H / 2,
                      width=W, height=H)
    outputs = DataparserOutputs(image_filenames=list(paths), cameras=cameras,
                                scene_box=SceneBox(aabb=torch.tensor([[-1.0] * 3, [1.0] * 3])))
    dataset = InputDataset(outputs)
    return np.stack([dataset.get_numpy_image(i)[..., :3] for i in range(n)])


@pytest.mark.parametrize("kind", ["grey16", "palette", "rgba", "grey8"])
def test_16bit_grey_palette_alpha_read_as_training_reads_them(tmp_path: Path, kind: str) -> None:
    """Item 2: calibration and training see the same pixels: frames nerfstudio would decode differently (16-bit
    grey wraps, a palette gives indices) are converted once to 8-bit RGB in <output>/frames/."""
    rng = np.random.default_rng(1)
    (tmp_path / "images").mkdir()
    expected = []
    for i in range(N):
        grey16 = rng.integers(0, 65536, size=(H, W), dtype=np.uint16)
        path = tmp_path / "images" / f"{i:05d}.png"
        if kind == "grey16":
            cv2.imwrite(str(path), grey16)
            expected.append(np.repeat(np.rint(grey16 / 257.0).astype(np.uint8)[..., None], 3, axis=2))
        elif kind == "grey8":
            cv2.imwrite(str(path), (grey16 >> 8).astype(np.uint8))
            expected.append(np.repeat((grey16 >> 8).astype(np.uint8)[..., None], 3, axis=2))
        elif kind == "palette":
            index = (grey16 % 4).astype(np.uint8)
            palette = [0, 0, 0, 250, 10, 10, 10, 250, 10, 10, 10, 250]
            img = Image.fromarray(index, mode="P")
            img.putpalette(palette + [0] * (768 - len(palette)))
            img.save(path)
            expected.append(np.asarray(palette, np.uint8).reshape(-1, 3)[index])
        else:
            rgba = rng.integers(0, 256, size=(H, W, 4), dtype=np.uint8)
            Image.fromarray(rgba, mode="RGBA").save(path)
            expected.append(rgba[..., :3])
    out = tmp_path / "out"
    frames = load_frames(tmp_path, cache_dir=out)
    np.testing.assert_array_equal(frames.rgb, np.stack(expected))
    np.testing.assert_array_equal(_nerfstudio_pixels(frames.image_paths), frames.rgb)
    if kind == "grey8":  # nerfstudio reads 8-bit grey as we do: the inputs themselves are used
        assert frames.image_paths[0].parent == tmp_path / "images" and not (out / "frames").exists()
    else:
        assert all(p.parent == out / "frames" for p in frames.image_paths)
        stamps = [p.stat().st_mtime_ns for p in frames.image_paths]
        assert [p.stat().st_mtime_ns for p in load_frames(tmp_path, cache_dir=out).image_paths] == stamps
        frames.image_paths[1].write_bytes(b"damaged")  # a damaged conversion is redone, never given to training
        again = load_frames(tmp_path, cache_dir=out)
        np.testing.assert_array_equal(_nerfstudio_pixels(again.image_paths), frames.rgb)


@pytest.mark.parametrize("ext", [".jpg", ".png"])
def test_truncated_frame_is_refused(tmp_path: Path, ext: str) -> None:
    """Item 3: a frame cut in half is refused (libjpeg only warns and decodes the rest grey)."""
    paths = write_pngs(tmp_path / "images", smooth_rgb(), ext=ext)
    data = paths[2].read_bytes()
    paths[2].write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match=rf"00002\{ext}: unreadable, truncated"):
        load_frames(tmp_path)


def test_frames_plus_a_video_is_ambiguous(tmp_path: Path) -> None:
    """Item 6: frames and one video in one folder: refused, naming both readings; each one can be given."""
    write_pngs(tmp_path, smooth_rgb())
    write_video(tmp_path / "clip.avi", smooth_rgb(), "MJPG")
    with pytest.raises(InputError, match=r"ambiguous.*video .*clip\.avi.* or as the 5 images"):
        load_frames(tmp_path)
    assert len(load_frames(tmp_path / "clip.avi")) == N
    (tmp_path / "images").mkdir()
    with pytest.raises(InputError, match=r"ambiguous.*frames in .*images"):
        load_frames(tmp_path)


def test_output_folder_is_never_read_as_input(tmp_path: Path) -> None:
    """Item 6: --output equal to the flat frame folder is refused (its tracks.mp4 would be the next run's
    video); an output folder given as --data is refused too."""
    write_pngs(tmp_path / "flat", make_rgb())
    with pytest.raises(InputError, match=r"--output .*flat: is the input folder"):
        load_frames(tmp_path / "flat", cache_dir=tmp_path / "flat")
    write_pngs(tmp_path / "scene" / "images", make_rgb())
    for folder in (tmp_path / "scene", tmp_path / "scene" / "images"):
        with pytest.raises(InputError, match="is the input folder"):
            load_frames(tmp_path / "scene", cache_dir=folder)
    out = tmp_path / "scene" / "sc4dgs"
    write_pngs(out, make_rgb())
    (out / "tracks.npz").write_bytes(b"")
    with pytest.raises(InputError, match=r"an sc4dgs output folder \(holds tracks.npz\)"):
        load_frames(out)


def test_unpadded_names_sort_naturally(tmp_path: Path) -> None:
    """Item 7: frame_1 ... frame_12 are read in number order, not as text (frame_10 after frame_9)."""
    rgb = make_rgb(12)
    names = [f"frame_{i + 1}" for i in range(12)]
    write_pngs(tmp_path / "images", rgb, names)
    write_masks(tmp_path / "masks", np.zeros((12, H, W), bool), names)
    frames = load_frames(tmp_path)
    assert frames.names == names
    np.testing.assert_array_equal(frames.rgb, rgb)


def test_masks_with_wrong_extension_are_named(tmp_path: Path) -> None:
    """Item 7: masks saved as .jpg are reported, not ignored."""
    write_pngs(tmp_path / "images", make_rgb())
    write_pngs(tmp_path / "masks", make_rgb(), ext=".jpg")
    with pytest.raises(InputError, match=r"masks/00000\.jpg: masks must be PNG"):
        load_frames(tmp_path)


# --- video decoding options ---------------------------------------------------------------------------------------


def numbered_rgb(n: int, width: int = 64, height: int = 48) -> np.ndarray:
    """Frames whose grey level tells their index (8 levels apart: lossy codecs keep them apart)."""
    return np.repeat((np.arange(n, dtype=np.uint8) * 8)[:, None, None, None], 3, -1) * np.ones(
        (1, height, width, 1), dtype=np.uint8)  # [N, H, W, 3]


def write_video_fps(path: Path, rgb: np.ndarray, fps: float, fourcc: str = "mp4v") -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (rgb.shape[2], rgb.shape[1]))
    assert writer.isOpened()
    for img in rgb:
        writer.write(cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    writer.release()


def decoded_indices(frames) -> np.ndarray:
    return np.rint(frames.rgb.reshape(len(frames), -1).mean(1) / 8).astype(int)


def test_select_frame_indices():
    np.testing.assert_array_equal(select_frame_indices(10, 30, 0, 0), np.arange(10))
    np.testing.assert_array_equal(select_frame_indices(30, 30, 10, 0), np.arange(0, 30, 3))
    np.testing.assert_array_equal(select_frame_indices(30, 30, 60, 0), np.arange(30))  # no upsampling
    np.testing.assert_array_equal(select_frame_indices(30, 0, 10, 0), np.arange(30))  # unknown rate: all
    np.testing.assert_array_equal(select_frame_indices(30, 30, 0, 4), [0, 10, 19, 29])  # first and last kept
    np.testing.assert_array_equal(select_frame_indices(30, 30, 10, 4), [0, 9, 18, 27])
    at_2997 = select_frame_indices(300, 29.97, 10, 0)
    assert len(at_2997) == 100 and np.all(np.diff(at_2997) >= 2) and np.all(np.diff(at_2997) <= 3)


def test_video_target_fps_and_max_frames(tmp_path: Path) -> None:
    video = tmp_path / "clip.mp4"
    write_video_fps(video, numbered_rgb(30), fps=30)
    frames = load_frames(video, video=VideoOptions(target_fps=10))
    np.testing.assert_array_equal(decoded_indices(frames), np.arange(0, 30, 3))
    assert frames.names == [f"{i:05d}" for i in range(0, 30, 3)]  # named after their index in the video
    np.testing.assert_allclose(frames.times, np.arange(0, 30, 3) / 27, atol=1e-6)
    frames = load_frames(video, video=VideoOptions(max_frames=4))  # another setting: decoded again
    np.testing.assert_array_equal(decoded_indices(frames), [0, 10, 19, 29])
    np.testing.assert_allclose(frames.times, np.array([0, 10, 19, 29]) / 29, atol=1e-6)
    source = json.loads((tmp_path / "sc4dgs" / "frames" / "source.json").read_text())
    assert source["max_frames"] == 4 and source["decoded"]["source_frames"] == 30
    assert source["decoded"]["fps"] == pytest.approx(30)
    assert len(list((tmp_path / "sc4dgs" / "frames").glob("*.png"))) == 4  # the old selection replaced
    written = [p.stat().st_mtime_ns for p in frames.image_paths]
    assert [p.stat().st_mtime_ns for p in load_frames(video, video=VideoOptions(max_frames=4)).image_paths] == written


def test_video_resized_to_the_long_side_and_given_masks_follow(tmp_path: Path) -> None:
    video = tmp_path / "clip.avi"
    rgb = smooth_rgb(6, width=200, height=100)
    write_video(video, rgb, "MJPG")
    masks = np.zeros((6, 100, 200), dtype=bool)  # one per video frame, at the video's size
    masks[:, 20:40, 50:90] = True
    write_masks(tmp_path / "masks", masks)
    frames = load_frames(video, video=VideoOptions(max_long_side_px=64, max_frames=3))
    assert (frames.width, frames.height) == (64, 32)
    expected = cv2.resize(cv2.cvtColor(rgb[0], cv2.COLOR_RGB2BGR), (64, 32), interpolation=cv2.INTER_AREA)
    assert np.abs(frames.rgb[0].astype(int) - expected[..., ::-1]).mean() < 8
    assert frames.masks.shape == (3, 32, 64)
    box = np.zeros((32, 64), dtype=bool)
    box[6:13, 16:29] = True  # rows 20-40 -> 6.4-12.8, columns 50-90 -> 16-28.8: any covered pixel is moving
    np.testing.assert_array_equal(frames.masks[1], box)
    assert [p.name for p in frames.mask_paths] == ["00000.png", "00002.png", "00005.png"]  # the kept frames' masks
    unresized = load_frames(video, cache_dir=tmp_path / "full", video=VideoOptions(max_long_side_px=0))
    assert (unresized.width, unresized.height) == (200, 100) and len(unresized) == 6
    images = tmp_path / "big"
    write_pngs(images / "images", make_rgb(3, 200, 100))
    assert load_frames(images, video=VideoOptions(max_long_side_px=64)).width == 200  # image folders as given


def test_video_rotation_flag_is_applied(tmp_path: Path) -> None:
    import subprocess

    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    landscape = tmp_path / "landscape.mp4"
    rgb = np.zeros((4, 48, 64, 3), dtype=np.uint8)
    rgb[:, :10, :20] = 255  # a white block in the top-left corner
    write_video_fps(landscape, rgb, fps=10)
    (tmp_path / "phone").mkdir()
    portrait = tmp_path / "phone" / "clip.mp4"
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-display_rotation", "90", "-i",
                    str(landscape), "-c", "copy", str(portrait)], check=True)  # the flag a phone held upright sets
    frames = load_frames(portrait)
    assert (frames.width, frames.height) == (48, 64)
    expected = np.rot90(rgb[0], k=1)  # 90 degrees counter-clockwise: the block goes to the bottom-left corner
    assert np.abs(frames.rgb[0].astype(int) - expected).mean() < 8
    source = json.loads((tmp_path / "phone" / "sc4dgs" / "frames" / "source.json").read_text())
    assert source["decoded"]["rotation_deg"] in (90, 270)


def test_decoding_holds_only_the_kept_frames(tmp_path: Path) -> None:
    import tracemalloc

    video = tmp_path / "clip.avi"
    write_video(video, smooth_rgb(60, width=320, height=240), "MJPG")
    tracemalloc.start()
    decoded = decode_video(video, VideoOptions(max_frames=3, max_long_side_px=0))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    frame_bytes = 320 * 240 * 3
    assert len(decoded.rgb) == 3 and decoded.source_frames == 60
    assert peak < 12 * frame_bytes  # the whole clip would be 60 frames


def test_bad_video_options_are_named(tmp_path: Path) -> None:
    write_video(tmp_path / "clip.avi", smooth_rgb(), "MJPG")
    with pytest.raises(InputError, match=r"--max-frames 2: must be 0"):
        load_frames(tmp_path, video=VideoOptions(max_frames=2))
    with pytest.raises(InputError, match=r"--target-fps -1"):
        load_frames(tmp_path, video=VideoOptions(target_fps=-1))
    with pytest.raises(InputError, match=r"--max-long-side-px 8"):
        load_frames(tmp_path, video=VideoOptions(max_long_side_px=8))


def test_video_masks_one_per_decoded_frame(tmp_path: Path) -> None:
    write_video_fps(tmp_path / "clip.mp4", numbered_rgb(12), fps=12)
    write_masks(tmp_path / "masks", make_masks(4, 64, 48))  # one per kept frame
    frames = load_frames(tmp_path, video=VideoOptions(max_frames=4))
    np.testing.assert_array_equal(frames.masks, make_masks(4, 64, 48))
    write_masks(tmp_path / "masks", make_masks(5, 64, 48))
    with pytest.raises(InputError, match=r"5 masks for 12 video frames, 4 decoded"):
        load_frames(tmp_path, video=VideoOptions(max_frames=4))


def test_video_masks_of_another_size_are_refused(tmp_path: Path) -> None:
    write_video(tmp_path / "clip.avi", smooth_rgb(5, width=200, height=100), "MJPG")
    write_masks(tmp_path / "masks", make_masks(5, 150, 100))
    with pytest.raises(InputError, match=r"00000\.png: mask size 150x100 does not match the frames \(64x32\) or "
                                         r"the video \(200x100\)"):
        load_frames(tmp_path, video=VideoOptions(max_long_side_px=64))


def test_damaged_video_manifest_decodes_again(tmp_path: Path) -> None:
    write_video(tmp_path / "clip.avi", smooth_rgb(), "MJPG")
    frames = load_frames(tmp_path)
    source = tmp_path / "sc4dgs" / "frames" / "source.json"
    manifest = json.loads(source.read_text())
    manifest["decoded"] = {"indices": "junk"}
    source.write_text(json.dumps(manifest))
    again = load_frames(tmp_path)
    np.testing.assert_array_equal(again.rgb, frames.rgb)
    assert json.loads(source.read_text())["decoded"]["indices"] == list(range(N))
