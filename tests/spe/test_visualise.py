"""Tests for sc4dgs_ns/spe/visualise.py: id colours, the contact sheet and the video."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from sc4dgs_ns.frames import Frames
from sc4dgs_ns.geometry import normalised_times
from sc4dgs_ns.spe.extract import StructuralPoints
from sc4dgs_ns.spe.visualise import draw_frame, id_colors, write_track_pictures


def small_case(n: int = 5) -> tuple[Frames, StructuralPoints]:
    rgb = np.full((n, 48, 64, 3), 30, np.uint8)
    masks = np.zeros((n, 48, 64), bool)
    masks[:, :10, :10] = True
    frames = Frames(rgb=rgb, masks=masks, times=normalised_times(n), names=[f"f{i}" for i in range(n)],
                    image_paths=[], source=Path("."))
    points_2d = np.full((n, 4, 2), -1, np.float32)
    point_ids = np.full((n, 4), -1, np.int32)
    for i in range(n):
        points_2d[i, :2] = [[20.5 + i, 20.5], [40.5, 30.5 + i]]
        point_ids[i, :2] = [0, 1]
    points = StructuralPoints(points_2d=points_2d, point_ids=point_ids, num_points=2, image_size=(64, 48),
                              frame_names=frames.names, times=frames.times, config_json="{}")
    return frames, points


def test_id_colors_are_stable_and_distinct() -> None:
    colors = id_colors(np.arange(50))
    assert colors.shape == (50, 3) and colors.dtype == np.uint8
    np.testing.assert_array_equal(id_colors(np.array([7])), colors[7:8])
    assert len({tuple(c) for c in colors.tolist()}) > 40


def test_draw_frame_marks_points_in_their_color_and_tints_the_mask() -> None:
    frames, points = small_case()
    img = draw_frame(frames, points, 2)
    np.testing.assert_array_equal(img[int(points.points_2d[2, 0, 1]), int(points.points_2d[2, 0, 0])],
                                  id_colors(np.array([0]))[0])
    assert img[5, 5, 0] > img[5, 5, 1]  # moving area tinted red
    np.testing.assert_array_equal(img[45, 60], frames.rgb[2, 45, 60])  # elsewhere untouched


def test_pictures_are_written(tmp_path: Path) -> None:
    frames, points = small_case()
    sheet, video = write_track_pictures(frames, points, tmp_path)
    assert cv2.imread(str(sheet)) is not None
    capture = cv2.VideoCapture(str(video))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == len(frames)
    capture.release()
