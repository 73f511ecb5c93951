"""Tests for sc4dgs_ns/spe/trackers.py: Lucas-Kanade accuracy, convention and drops; the ONNX CoTracker wrapper
(loading, signature errors, windowing and chaining) on tiny ONNX models built here with onnx.helper."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.spe.candidates import structural_candidates
from sc4dgs_ns.spe.config import SpeConfig
from sc4dgs_ns.spe.trackers import LucasKanadeTracker, OnnxCoTracker, make_tracker
from spe_fixtures import blob_texture, translated_video


def _queries(frame: int, xy: np.ndarray) -> np.ndarray:
    return np.concatenate([np.full((len(xy), 1), frame, np.float32), xy.astype(np.float32)], axis=1)


# --- Lucas-Kanade --------------------------------------------------------------------------------------------------


def test_lk_sub_pixel_accuracy_on_translation() -> None:
    step = (0.37, -0.23)
    video = translated_video(8, 96, 128, step)
    xy = structural_candidates(video[0], None, 50, 150, 7, 16)
    tracks, visible = LucasKanadeTracker().track(video, _queries(0, xy))
    assert visible[0].mean() > 0.3  # plain-edge points are not trackable and are invisible from the start
    expected = xy[None] + np.arange(8)[:, None, None] * np.array(step)[None, None]
    errors = np.linalg.norm(tracks - expected, axis=-1)[visible]
    assert np.median(errors) < 0.05 and errors.max() < 0.3
    assert (visible[1:] <= visible[:-1]).all()  # once dropped, never visible again


def test_lk_pixel_convention_integer_shift() -> None:
    video = np.stack([np.roll(blob_texture(80, 100, seed=3), (2 * t, 3 * t), axis=(0, 1)) for t in range(4)])
    xy = structural_candidates(video[0], None, 50, 150, 7, 20)
    tracks, visible = LucasKanadeTracker().track(video, _queries(0, xy))
    expected = xy[None] + np.arange(4)[:, None, None] * np.array([3.0, 2.0])
    assert visible[-1].sum() > 5
    np.testing.assert_allclose(tracks[visible], expected[visible], atol=0.02)


def test_lk_drops_points_when_the_content_changes() -> None:
    video = translated_video(6, 80, 100, (0.5, 0.0))
    video[3] = blob_texture(80, 100, seed=9)  # a different picture: every point is lost there
    xy = structural_candidates(video[0], None, 50, 150, 7, 12)
    _, visible = LucasKanadeTracker().track(video, _queries(0, xy))
    assert visible[2].sum() > 5
    assert not visible[3:].any()


def test_lk_plain_edge_is_not_trackable() -> None:
    img = np.zeros((60, 80, 3), np.uint8)
    img[:, 40:] = 200  # one vertical edge, no corner
    video = np.stack([img] * 3)
    _, visible = LucasKanadeTracker().track(video, _queries(0, np.array([[40.5, 30.5]])))
    assert not visible.any()


def test_lk_queries_on_later_frames() -> None:
    video = translated_video(6, 80, 100, (0.5, 0.25))
    xy = structural_candidates(video[2], None, 50, 150, 7, 12)[:20]
    tracks, visible = LucasKanadeTracker().track(video, _queries(2, xy))
    assert not visible[:2].any() and visible[2].any()
    np.testing.assert_allclose(tracks[2], xy)


# --- ONNX CoTracker wrapper ----------------------------------------------------------------------------------------


def shift_model(path: Path, shift_xy: tuple[float, float], x_limit: float = 1e9, time_len=None, size_hw=None,
                input_names=("video", "queries")) -> Path:
    """A stand-in for CoTracker: tracks[t, q] = xy_q + (t - t_q) * shift (model pixels), visible while x < x_limit."""
    t_dim = time_len if time_len is not None else "T"
    h_dim, w_dim = size_hw if size_hw is not None else ("H", "W")
    video = helper.make_tensor_value_info(input_names[0], TensorProto.FLOAT, [1, t_dim, 3, h_dim, w_dim])
    queries = helper.make_tensor_value_info(input_names[1], TensorProto.FLOAT, [1, "Q", 3])
    tracks = helper.make_tensor_value_info("tracks", TensorProto.FLOAT, [1, t_dim, "Q", 2])
    visibility = helper.make_tensor_value_info("visibility", TensorProto.FLOAT, [1, t_dim, "Q"])
    const = lambda name, values, dtype=TensorProto.FLOAT: helper.make_node(  # noqa: E731
        "Constant", [], [name], value=helper.make_tensor(name + "_v", dtype, [len(values)], values))
    nodes = [
        helper.make_node("Shape", [input_names[0]], ["shape"]),
        const("one_i", [1], TensorProto.INT64), const("two_i", [2], TensorProto.INT64),
        const("zero_i", [0], TensorProto.INT64), const("three_i", [3], TensorProto.INT64),
        helper.make_node("Slice", ["shape", "one_i", "two_i"], ["t_len"]),
        helper.make_node("Squeeze", ["t_len", "zero_i"], ["t_scalar"]),
        helper.make_node("Cast", ["t_scalar"], ["t_float"], to=TensorProto.FLOAT),
        helper.make_node("Constant", [], ["zero_f"], value=helper.make_tensor("z", TensorProto.FLOAT, [], [0.0])),
        helper.make_node("Constant", [], ["one_f"], value=helper.make_tensor("o", TensorProto.FLOAT, [], [1.0])),
        helper.make_node("Range", ["zero_f", "t_float", "one_f"], ["times"]),  # [T]
        const("time_shape", [1, -1, 1, 1], TensorProto.INT64),
        helper.make_node("Reshape", ["times", "time_shape"], ["times4"]),  # [1, T, 1, 1]
        helper.make_node("Slice", [input_names[1], "zero_i", "one_i", "two_i"], ["tq"]),  # [1, Q, 1]
        helper.make_node("Slice", [input_names[1], "one_i", "three_i", "two_i"], ["xy"]),  # [1, Q, 2]
        helper.make_node("Unsqueeze", ["tq", "one_i"], ["tq4"]),  # [1, 1, Q, 1]
        helper.make_node("Unsqueeze", ["xy", "one_i"], ["xy4"]),  # [1, 1, Q, 2]
        helper.make_node("Sub", ["times4", "tq4"], ["dt"]),  # [1, T, Q, 1]
        const("shift", list(shift_xy)),
        helper.make_node("Mul", ["dt", "shift"], ["motion"]),
        helper.make_node("Add", ["xy4", "motion"], ["tracks"]),
        helper.make_node("Slice", ["tracks", "zero_i", "one_i", "three_i"], ["x"]),  # [1, T, Q, 1]
        const("limit", [x_limit]),
        helper.make_node("Less", ["x", "limit"], ["inside"]),
        helper.make_node("Cast", ["inside"], ["inside_f"], to=TensorProto.FLOAT),
        const("three_axis", [3], TensorProto.INT64),
        helper.make_node("Squeeze", ["inside_f", "three_axis"], ["visibility"]),
    ]
    graph = helper.make_graph(nodes, "shift", [video, queries], [tracks, visibility])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    onnx.save(model, path)
    return path


def test_onnx_windowing_chains_tracks(tmp_path: Path) -> None:
    shift = (1.5, -0.5)
    model = shift_model(tmp_path / "m.onnx", shift, time_len=4)
    tracker = OnnxCoTracker(model, overlap=2)
    assert tracker.window == 4
    video = np.zeros((13, 40, 60, 3), np.uint8)
    queries = np.array([[0, 5.5, 30.5], [3, 10.0, 20.0], [9, 2.25, 33.75]], np.float32)
    tracks, visible = tracker.track(video, queries)
    for q, (t0, x0, y0) in enumerate(queries):
        t = np.arange(int(t0), 13)
        expected = np.stack([x0 + (t - t0) * shift[0], y0 + (t - t0) * shift[1]], -1)
        np.testing.assert_allclose(tracks[int(t0):, q], expected, atol=1e-4)
        assert visible[int(t0):, q].all() and not visible[:int(t0), q].any()


def test_onnx_visibility_stops_chaining(tmp_path: Path) -> None:
    model = shift_model(tmp_path / "m.onnx", (2.0, 0.0), x_limit=20.0, time_len=5)
    tracker = OnnxCoTracker(model, overlap=1)
    video = np.zeros((20, 30, 40, 3), np.uint8)
    tracks, visible = tracker.track(video, np.array([[0, 4.5, 10.5]], np.float32))
    # model x (OpenCV pixels) = 4 + 2 t < 20 while t < 8: visible on frames 0..7, then never again
    np.testing.assert_array_equal(visible[:, 0], np.arange(20) < 8)
    np.testing.assert_allclose(tracks[:8, 0, 0], 4.5 + 2 * np.arange(8), atol=1e-4)


def test_onnx_dynamic_window_and_resizing(tmp_path: Path) -> None:
    dynamic = OnnxCoTracker(shift_model(tmp_path / "d.onnx", (1.0, 1.0)))
    assert dynamic.window is None and dynamic.model_hw is None
    video = np.zeros((7, 24, 32, 3), np.uint8)
    tracks, _ = dynamic.track(video, np.array([[1, 3.0, 4.0]], np.float32))
    np.testing.assert_allclose(tracks[1:, 0, 0], 3.0 + np.arange(6), atol=1e-4)
    fixed = OnnxCoTracker(shift_model(tmp_path / "f.onnx", (1.0, 0.0), time_len=3, size_hw=(12, 16)), overlap=1)
    assert fixed.model_hw == (12, 16)
    tracks, visible = fixed.track(video, np.array([[0, 10.0, 6.0]], np.float32))
    # one model pixel is two image pixels: the track moves 2 px per frame in the image, y stays put
    np.testing.assert_allclose(tracks[:, 0, 0], 10.0 + 2 * np.arange(7), atol=1e-4)
    np.testing.assert_allclose(tracks[:, 0, 1], 6.0, atol=1e-4)
    assert visible.all()


def test_onnx_bad_models(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        OnnxCoTracker(tmp_path / "missing.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"definitely not protobuf" * 10)
    with pytest.raises(InputError, match="not a loadable ONNX model"):
        OnnxCoTracker(junk)
    wrong = shift_model(tmp_path / "wrong.onnx", (0.0, 0.0), input_names=("frames", "queries"))
    with pytest.raises(InputError, match="wrong ONNX signature"):
        OnnxCoTracker(wrong)
    fixed = shift_model(tmp_path / "fixed.onnx", (0.0, 0.0), time_len=4)
    with pytest.raises(InputError, match="--onnx-window=6"):
        OnnxCoTracker(fixed, window=6)
    with pytest.raises(InputError, match="--onnx-overlap=4"):
        OnnxCoTracker(fixed, overlap=4)


def test_make_tracker(tmp_path: Path) -> None:
    assert isinstance(make_tracker(SpeConfig()), LucasKanadeTracker)
    model = shift_model(tmp_path / "m.onnx", (0.0, 0.0), time_len=8)
    tracker = make_tracker(SpeConfig(tracker="cotracker-onnx", onnx_model=model, onnx_overlap=3))
    assert isinstance(tracker, OnnxCoTracker) and tracker.overlap == 3
    with pytest.raises(InputError, match="--onnx-model"):
        make_tracker(SpeConfig(tracker="cotracker-onnx"))


def _warped_pair(height: int, width: int, H: np.ndarray, seed: int = 4) -> np.ndarray:
    """``[2, H, W, 3]``: a texture and the same texture under the homography ``H`` (OpenCV pixels)."""
    import cv2

    img = blob_texture(height, width, seed=seed, num_shapes=int(300 * height * width / 19200))
    return np.stack([img, cv2.warpPerspective(img, H, (width, height), flags=cv2.INTER_CUBIC)])


def test_lk_follows_a_displacement_beyond_the_pyramid_with_the_feature_homography() -> None:
    """One frame per camera position: a 90 px shift with a 4 degree roll and 5 % zoom, beyond the pyramid's reach.
    The plain flow loses the points (or lands on look-alikes); the SIFT homography seeds it to sub-pixel."""
    import cv2

    angle = np.radians(4.0)
    H = np.array([[1.05 * np.cos(angle), -1.05 * np.sin(angle), 90.0],
                  [1.05 * np.sin(angle), 1.05 * np.cos(angle), -10.0], [0.0, 0.0, 1.0]])
    video = _warped_pair(240, 320, H)
    xy = structural_candidates(video[0], None, 50, 150, 7, 12)
    expected = cv2.perspectiveTransform((xy - 0.5).reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2) + 0.5
    in_view = (expected > 12).all(1) & (expected < [320 - 12, 240 - 12]).all(1)
    xy, expected = xy[in_view], expected[in_view]
    plain_tracks, plain_visible = LucasKanadeTracker(guided_below=0).track(video, _queries(0, xy))
    plain_right = np.linalg.norm(plain_tracks[1] - expected, axis=-1) < 0.5
    tracks, visible = LucasKanadeTracker().track(video, _queries(0, xy))
    errors = np.linalg.norm(tracks[1] - expected, axis=-1)[visible[1]]
    print(f"trackable {visible[0].sum()}, plain flow right {(plain_visible[1] & plain_right).sum()}, "
          f"guided kept {visible[1].sum()}, median error {np.median(errors):.3f} px, max {errors.max():.3f} px")
    assert (plain_visible[1] & plain_right).sum() < 0.3 * visible[0].sum()
    assert visible[1].sum() > 0.6 * visible[0].sum() and np.median(errors) < 0.05 and errors.max() < 0.5
