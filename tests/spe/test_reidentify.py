"""Re-identification of lost structural points: an occluder hides part of a panning texture; points that come out
on its far side keep their ids, at their true positions, and wrong candidates are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sc4dgs_ns.frames import Frames
from sc4dgs_ns.geometry import normalised_times
from sc4dgs_ns.spe.config import SpeConfig
from sc4dgs_ns.spe.extract import extract_structural_points
from sc4dgs_ns.spe.reidentify import ReidOptions, Sightings, epipolar_distance_px, first_patches, reidentify

from spe_fixtures import translated_video

STEP = (2.0, 0.0)  # texture motion, pixels per frame


def occluded_pan(num_frames: int = 40, height: int = 160, width: int = 320) -> Frames:
    """The texture pans right by STEP; a grey band (a 'moving object' in the masks) stands in the middle third."""
    rgb = translated_video(num_frames, height, width, STEP, seed=3)
    masks = np.zeros(rgb.shape[:3], bool)
    masks[:, :, 150:166] = True
    rgb[masks] = 128
    return Frames(rgb=rgb, masks=masks, times=normalised_times(num_frames),
                  names=[f"{i:05d}" for i in range(num_frames)],
                  image_paths=[Path(f"{i:05d}.png") for i in range(num_frames)], source=Path("."))


@pytest.fixture(scope="module")
def pan_points():
    frames = occluded_pan()
    return {reid: extract_structural_points(frames, SpeConfig(reidentify=reid), progress=False)
            for reid in (False, True)}


def _errors(points) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per observation (sorted by id, frame): id, frame, distance from where the id's first sighting moved with the
    texture, and whether it is the first sighting after a gap (a re-identification)."""
    frame, ids, uv = points.observations()
    order = np.lexsort((frame, ids))
    frame, ids, uv = frame[order], ids[order], uv[order]
    same = np.r_[False, ids[1:] == ids[:-1]]
    start = np.maximum.accumulate(np.where(same, 0, np.arange(len(ids))))
    expected = uv[start] + (frame - frame[start])[:, None] * np.array(STEP)
    return ids, frame, np.linalg.norm(uv - expected, axis=1), same & (np.r_[0, np.diff(frame)] > 1)


def test_reappearing_points_keep_their_ids_and_true_positions(pan_points) -> None:
    before, after = pan_points[False], pan_points[True]
    ids0, _, error0, jump0 = _errors(before)
    ids, frame, error, jump = _errors(after)
    assert not jump0.any() and jump.sum() >= 3  # points came out of the band under their old ids
    assert np.bincount(ids).mean() > np.bincount(ids0).mean() and after.num_points < before.num_points
    assert error[jump].max() < 0.5  # measured 0.11 px
    assert np.percentile(error, 99) <= np.percentile(error0, 99) + 0.1  # no more outliers than without
    uv = after.observations()[2]
    assert not occluded_pan().masks[after.observations()[0], uv[:, 1].astype(int), uv[:, 0].astype(int)].any()


def test_candidates_off_the_epipolar_line_or_patch_are_refused() -> None:
    rgb = translated_video(2, 96, 160, (6.0, 0.0), seed=4)
    grey = [np.ascontiguousarray(f.mean(-1).astype(np.uint8)) for f in rgb]
    rng = np.random.default_rng(0)
    shared = rng.uniform([20, 20], [140, 76], (40, 2))
    lost = np.array([[50.5, 40.5], [90.5, 60.5]])
    options = ReidOptions()
    templates = first_patches(grey[0], lost, options.window_px)
    last = Sightings(grey[0], lost, shared, shared + [6.0, 0.0])
    xy, found = reidentify(last, templates, grey[1], options)
    assert found.all() and np.abs(xy - (lost + [6.0, 0.0])).max() < 0.3
    wrong = first_patches(grey[0], lost + [0.0, 9.0], options.window_px)  # another place's patch
    _, found = reidentify(last, wrong, grey[1], options)
    assert not found.any()
    F = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # horizontal motion: lines y' = y
    assert np.allclose(epipolar_distance_px(F, lost, lost + [7.0, 0.0]), 0.0)
    assert np.allclose(epipolar_distance_px(F, lost, lost + [7.0, 2.0]), 2.0)


def test_config_rejects_bad_reid_options() -> None:
    from sc4dgs_ns.errors import InputError

    with pytest.raises(InputError, match="--reid-min-shared"):
        SpeConfig(reid_min_shared=4).validate()
    with pytest.raises(InputError, match="--reid-max-gap"):
        SpeConfig(reid_max_gap=0).validate()
