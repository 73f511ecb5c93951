"""Tests for sc4dgs_ns/spe/extract.py: Algorithm 1 behaviour on hand-made inputs (fake trackers), tracks.npz, and
the acceptance criteria on the synthetic orbit scene (GT cameras and depth) and the real DAVIS clip."""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
import pytest

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.frames import Frames, load_frames
from sc4dgs_ns.geometry import normalised_times, project_points
from sc4dgs_ns.spe.config import SpeConfig
from sc4dgs_ns.spe.extract import (TRACKS_KEYS, StructuralPoints, extract_structural_points, run_spe,
                                   spaced_random_subset)
from spe_fixtures import blob_texture, translated_video


def make_frames(rgb: np.ndarray, masks: np.ndarray | None = None) -> Frames:
    n = len(rgb)
    return Frames(rgb=rgb, masks=masks, times=normalised_times(n), names=[f"{i:05d}" for i in range(n)],
                  image_paths=[Path(f"{i:05d}.png") for i in range(n)], source=Path("."))


class LifetimeTracker:
    """Fake tracker: points stay put and are visible for 2..7 frames, set by their position."""

    def track(self, frames_rgb: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t0, xy = queries[:, 0].astype(int), queries[:, 1:3]
        life = 2 + (np.floor(xy[:, 0]) * 7 + np.floor(xy[:, 1]) * 13).astype(int) % 6  # [Q]
        t = np.arange(len(frames_rgb))[:, None]
        return np.repeat(xy[None], len(frames_rgb), 0), (t >= t0) & (t < t0 + life)


class DriftTracker:
    """Fake tracker: points move right by 3 px per frame and are always visible."""

    def track(self, frames_rgb: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.arange(len(frames_rgb))[:, None] - queries[None, :, 0]  # [T, Q]
        tracks = np.repeat(queries[None, :, 1:3], len(frames_rgb), 0).copy()
        tracks[..., 0] += 3.0 * np.maximum(t, 0)
        return tracks, t >= 0


class FlakyTracker(LifetimeTracker):
    """Fake tracker whose full-length tracks lose half the points right after their first frame, although the
    two-frame survival check saw them survive: those become 3D points seen once."""

    def track(self, frames_rgb: np.ndarray, queries: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tracks, visible = super().track(frames_rgb, queries)
        if len(frames_rgb) > 2:
            visible[1:, ::2] = False
        return tracks, visible


def id_sets(points: StructuralPoints) -> list[set[int]]:
    return [set(row[row >= 0].tolist()) for row in points.point_ids]


def test_reseeding_happens_exactly_below_num() -> None:
    frames = make_frames(np.repeat(blob_texture(120, 160)[None], 25, axis=0))
    config = SpeConfig(points_per_frame=30, reseed_threshold=20, min_distance_px=5.0)
    points = extract_structural_points(frames, config, tracker=LifetimeTracker(), progress=False)
    sets = id_sets(points)
    assert len(sets[0]) == 20  # num new points on the first frame
    seeded_frames = 0
    for i in range(1, len(sets) - 1):
        survivors, new = sets[i] & sets[i - 1], sets[i] - sets[i - 1]
        assert bool(new) == (len(survivors) < 20), f"frame {i}: {len(survivors)} survivors, {len(new)} new"
        if new:
            seeded_frames += 1
            assert len(new) == min(20, 30 - len(survivors))
            assert sorted(new) == list(range(max(set().union(*sets[:i])) + 1, max(new) + 1))  # H .. H + k - 1
    assert seeded_frames >= 5
    assert not sets[-1] - sets[-2]  # nothing is seeded on the last frame
    assert (points.counts() <= 30).all()


def test_points_lose_credit_on_the_mask() -> None:
    n, width = 12, 160
    masks = np.zeros((n, 120, width), dtype=bool)
    masks[:, :, 60:80] = True
    frames = make_frames(np.repeat(blob_texture(120, width, seed=2)[None], n, axis=0), masks)
    config = SpeConfig(points_per_frame=40, reseed_threshold=30, mask_dilation_px=2, min_distance_px=5.0)
    points = extract_structural_points(frames, config, tracker=DriftTracker(), progress=False)
    frame, ids, xy = points.observations()
    cols = np.floor(xy[:, 0]).astype(int)
    assert len(ids) > 100
    assert not ((cols >= 58) & (cols < 82)).any()  # nothing on the dilated mask
    for pid in np.unique(ids):
        seen = np.sort(frame[ids == pid])
        assert (np.diff(seen) == 1).all()  # credit, once lost, never comes back
        if seen[-1] < n - 1:  # it ended: its next position is on the dilated mask or off the image
            next_x = xy[(ids == pid) & (frame == seen[-1])][0, 0] + 3.0
            assert (58 <= np.floor(next_x) < 82) or next_x >= width


def test_textureless_frame_gets_no_points_and_a_warning(caplog: pytest.LogCaptureFixture) -> None:
    rgb = translated_video(10, 96, 128, (0.5, 0.3))
    rgb[5] = 120  # flat grey
    masks = np.zeros(rgb.shape[:3], dtype=bool)
    masks[7] = True  # fully masked: no candidates either
    with caplog.at_level(logging.WARNING, logger="sc4dgs_ns.spe.extract"):
        points = extract_structural_points(make_frames(rgb, masks), SpeConfig(), progress=False)
    counts = points.counts()
    assert counts[5] == 0 and counts[7] == 0
    assert counts[6] == 0  # points seeded there could not survive into the fully masked frame 7
    assert (counts[[0, 1, 2, 3, 4, 8]] > 20).all()
    assert "no structural candidates" in caplog.text and "00005" in caplog.text and "00007" in caplog.text


def test_ids_seen_once_are_dropped_and_renumbered() -> None:
    frames = make_frames(np.repeat(blob_texture(120, 160, seed=4)[None], 15, axis=0))
    config = SpeConfig(points_per_frame=30, reseed_threshold=20, min_distance_px=5.0)
    points = extract_structural_points(frames, config, tracker=FlakyTracker(), progress=False)
    _, ids, _ = points.observations()
    seen = np.bincount(ids, minlength=points.num_points)
    assert points.num_points > 0 and (seen >= 2).all()  # every id 0 .. H-1 is used, each in >= 2 frames
    for row in points.point_ids:  # filled slots first, then -1
        k = (row >= 0).sum()
        assert (row[:k] >= 0).all() and (row[k:] == -1).all()
    assert np.all(points.points_2d[points.point_ids < 0] == -1)


def test_seed_makes_it_deterministic() -> None:
    frames = make_frames(translated_video(6, 96, 128, (0.4, 0.2)))
    a = extract_structural_points(frames, SpeConfig(seed=3), progress=False)
    b = extract_structural_points(frames, SpeConfig(seed=3), progress=False)
    c = extract_structural_points(frames, SpeConfig(seed=4), progress=False)
    np.testing.assert_array_equal(a.points_2d, b.points_2d)
    np.testing.assert_array_equal(a.point_ids, b.point_ids)
    assert not np.array_equal(a.points_2d, c.points_2d)


def test_spaced_subset_follows_the_priority_of_each_candidates_pixel() -> None:
    """Pixel j covers [j, j + 1): x = 3.99 takes pixel 3's priority, x = 4.0 pixel 4's; lowest first."""
    priority = np.zeros((2, 6))
    priority[0] = [0.5, 0.5, 0.5, 0.9, 0.1, 0.5]
    candidates = np.array([[3.99, 0.5], [4.0, 0.5]], np.float32)
    picked = spaced_random_subset(candidates, np.zeros((0, 2), np.float32), 2, 0.0, priority)
    np.testing.assert_array_equal(picked, candidates[::-1])
    priority[0, 3], priority[0, 4] = 0.1, 0.9
    picked = spaced_random_subset(candidates, np.zeros((0, 2), np.float32), 1, 0.0, priority)
    np.testing.assert_array_equal(picked, candidates[:1])

def test_a_slightly_larger_mask_leaves_the_other_picks_as_they_were() -> None:
    """The draw order is fixed per pixel: growing the mask by 2 px removes the candidates it covers, and the points
    away from it stay the same ones (a fresh permutation of the candidate list reshuffled them all)."""
    n, height, width = 8, 120, 160
    masks = np.zeros((n, height, width), dtype=bool)
    masks[:, 40:80, 60:100] = True
    rgb = np.repeat(blob_texture(height, width, seed=5)[None], n, axis=0)
    config = SpeConfig(points_per_frame=60, reseed_threshold=50, mask_dilation_px=0, min_distance_px=6.0)
    wider = np.stack([cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) for m in masks])
    picks = []
    for m in (masks, wider):
        points = extract_structural_points(make_frames(rgb, m), config, tracker=DriftTracker(), progress=False)
        xy = points.points_2d[0][points.point_ids[0] >= 0]  # [K, 2] the first frame's points
        far = (xy[:, 0] < 50) | (xy[:, 0] > 110) | (xy[:, 1] < 30) | (xy[:, 1] > 90)  # > 8 px from both masks
        picks.append({tuple(p) for p in np.round(xy[far], 2).tolist()})
    assert len(picks[0]) >= 30
    assert len(picks[0] & picks[1]) >= 0.9 * len(picks[0])


def test_tracks_npz_round_trip(tmp_path: Path) -> None:
    frames = make_frames(translated_video(5, 96, 128, (0.4, 0.2)))
    points = extract_structural_points(frames, SpeConfig(points_per_frame=40, reseed_threshold=30), progress=False)
    path = points.save(tmp_path / "tracks.npz")
    with np.load(path) as data:
        assert set(TRACKS_KEYS) <= set(data.files)
        assert data["points_2d"].dtype == np.float32 and data["points_2d"].shape == (5, 40, 2)
        assert data["point_ids"].dtype == np.int32 and list(data["image_size"]) == [128, 96]
    loaded = StructuralPoints.load(path)
    np.testing.assert_array_equal(loaded.points_2d, points.points_2d)
    np.testing.assert_array_equal(loaded.point_ids, points.point_ids)
    assert loaded.num_points == points.num_points and loaded.frame_names == frames.names
    assert SpeConfig.from_json(loaded.config_json) == SpeConfig(points_per_frame=40, reseed_threshold=30)
    with pytest.raises(InputError, match="not found"):
        StructuralPoints.load(tmp_path / "none.npz")
    np.savez(tmp_path / "partial.npz", points_2d=points.points_2d)
    with pytest.raises(InputError, match="missing 'point_ids'"):
        StructuralPoints.load(tmp_path / "partial.npz")


def test_config_errors_name_the_option() -> None:
    with pytest.raises(InputError, match="--reseed-threshold"):
        SpeConfig(points_per_frame=10, reseed_threshold=20).validate()
    with pytest.raises(InputError, match="--maxfilter-window"):
        SpeConfig(maxfilter_window=4).validate()


# --- acceptance: synthetic orbit scene with exact ground truth ----------------------------------------------------


@pytest.fixture(scope="module")
def orbit_points(orbit_scene: Path) -> tuple[Frames, StructuralPoints]:
    frames = load_frames(orbit_scene)
    return frames, extract_structural_points(frames, SpeConfig(), progress=False)


def _gt_errors(orbit_scene: Path, points: StructuralPoints):
    """Per observation: reprojection error of its id's GT 3D point (GT back-projection of the id's first
    observation), the 3D distance of its own GT back-projection from that point in pixels at its depth, and
    whether the id's first observation sits on a depth edge (where GT depth, hence its 3D point, is undefined)."""
    from sc4dgs_ns.synth import load_ground_truth

    gt = load_ground_truth(orbit_scene)
    frame, ids, uv = points.observations()
    order = np.lexsort((frame, ids))
    frame, ids, uv = frame[order], ids[order], uv[order]
    first = np.r_[True, ids[1:] != ids[:-1]]
    anchor = {}
    for f, pid, p in zip(frame[first], ids[first], uv[first]):
        depth = gt.depth(int(f))
        r, c = int(p[1]), int(p[0])
        window = depth[max(r - 2, 0): r + 3, max(c - 2, 0): c + 3]
        edge = not np.isfinite(window).all() or window.max() / window.min() > 1.03
        anchor[pid] = (gt.points_world(int(f), p[None])[0], edge)
    reprojection, identity, on_edge = [], [], []
    for f, pid, p in zip(frame, ids, uv):
        point, edge = anchor[pid]
        projected, depth = project_points(point[None], gt.w2c[f], gt.K)
        reprojection.append(np.linalg.norm(projected[0] - p))
        identity.append(np.linalg.norm(gt.points_world(int(f), p[None])[0] - point) * gt.focal_px / depth[0])
        on_edge.append(edge)
    return gt, frame, ids, uv, np.array(reprojection), np.array(identity), np.array(on_edge)


@pytest.mark.slow  # the 320x240x60 orbit scene takes over a minute to render on 2 cores
def test_orbit_accuracy_and_structure(orbit_scene: Path, orbit_points) -> None:
    frames, points = orbit_points
    gt, frame, ids, uv, reprojection, identity, on_edge = _gt_errors(orbit_scene, points)
    assert np.median(reprojection) < 0.3
    # tracking failures (mostly at occlusion edges): 0.1-2.2 % of the observations over SPE seeds 0-9, 1.7 % at 0
    assert (reprojection > 2.0).mean() < 0.03
    assert not gt.masks[frame, uv[:, 1].astype(int), uv[:, 0].astype(int)].any()  # nothing on the GT mask
    assert (points.counts() >= 0.8 * points.point_ids.shape[1]).all()
    assert (np.bincount(ids, minlength=points.num_points) >= 2).all()
    # the same id is always the same physical point: every observation back-projects within 1 px of its 3D point
    ok_per_id = {}
    for pid, good in zip(ids[~on_edge], identity[~on_edge] < 1.0):
        ok_per_id[pid] = ok_per_id.get(pid, True) and bool(good)
    assert np.mean(list(ok_per_id.values())) >= 0.95


# --- real data ----------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_davis_end_to_end(shared_data: Path, tmp_path: Path) -> None:
    path = run_spe(shared_data / "davis-bmx-trees", tmp_path, SpeConfig(), progress=False)
    assert path == tmp_path / "tracks.npz"
    assert (tmp_path / "tracks.png").stat().st_size > 10_000 and (tmp_path / "tracks.mp4").stat().st_size > 10_000
    points = StructuralPoints.load(path)
    frames = load_frames(shared_data / "davis-bmx-trees")
    frame, ids, uv = points.observations()
    assert len(points) == 80 and points.image_size == (432, 240)
    assert not frames.masks[frame, uv[:, 1].astype(int), uv[:, 0].astype(int)].any()
    assert (points.counts() >= 50).all() and points.counts().mean() > 80
    assert (np.bincount(ids, minlength=points.num_points) >= 2).all()


def test_larger_frames_hold_more_points() -> None:
    from sc4dgs_ns.spe.extract import point_budget

    assert point_budget(SpeConfig(), 320, 240) == (100, 90)  # below 0.1 megapixels: the paper's tau and num
    assert point_budget(SpeConfig(), 960, 540) == (518, 467)
    assert point_budget(SpeConfig(points_per_megapixel=0), 1920, 1080) == (100, 90)


def _drift_from_true_motion(points, step: np.ndarray) -> np.ndarray:
    """Per later sighting of each track: distance (px) from where the true motion ``step`` [2] px a frame carries its
    first sighting."""
    frame, ids, uv = points.observations()
    first = {}
    errors = []
    for f, pid, xy in zip(frame, ids, uv):
        f0, xy0 = first.setdefault(pid, (f, xy))
        if f != f0:
            errors.append(np.linalg.norm(xy - xy0 - (f - f0) * step))
    return np.array(errors)


def test_tiny_frames_get_pixel_sizes_in_proportion() -> None:
    """A 96x72 video: the pixel sizes shrunk to its width (SpeConfig.sized_for) hold about twice the points of the
    sizes meant for larger frames (measured 44 vs 23 a frame), tracked as accurately (median 0.05 px from the true
    motion for both); the tracks record the settings as given."""
    step = np.array([0.6, 0.3])
    frames = make_frames(translated_video(8, 72, 96, tuple(step), seed=5))
    sized = extract_structural_points(frames, SpeConfig(), progress=False)
    fixed = extract_structural_points(frames, SpeConfig(small_frame_width_px=0), progress=False)
    assert sized.counts()[2:].mean() > 1.5 * fixed.counts()[2:].mean()
    errors = _drift_from_true_motion(sized, step)
    assert np.median(errors) < 0.1 and np.quantile(errors, 0.95) < 0.25
    assert SpeConfig.from_json(sized.config_json) == SpeConfig()


def test_blurred_tiny_frames_fill_up_with_corners() -> None:
    """A heavily blurred 96x72 video has few Canny edges (7 points a frame, measured); the Shi-Tomasi corners
    (corner_fill_quality) fill its frames (32), still tracked to 0.06 px median, 0.3 px at the 95th percentile
    (measured 0.06, 0.29). Frames of small_frame_width_px and more never use them."""
    import cv2

    step = np.array([0.6, 0.3])
    frames = make_frames(np.stack([cv2.GaussianBlur(f, (0, 0), 2.5)
                                   for f in translated_video(8, 72, 96, tuple(step), seed=5)]))
    filled = extract_structural_points(frames, SpeConfig(), progress=False)
    edges_only = extract_structural_points(frames, SpeConfig(corner_fill_quality=0), progress=False)
    assert filled.counts()[2:].mean() > 3 * edges_only.counts()[2:].mean()
    errors = _drift_from_true_motion(filled, step)
    assert np.median(errors) < 0.1 and np.quantile(errors, 0.95) < 0.4
    wide = make_frames(np.stack([cv2.GaussianBlur(f, (0, 0), 2.5)
                                 for f in translated_video(4, 150, 200, tuple(step), seed=5)]))
    with_option = extract_structural_points(wide, SpeConfig(), progress=False)
    without = extract_structural_points(wide, SpeConfig(corner_fill_quality=0), progress=False)
    assert np.array_equal(with_option.point_ids, without.point_ids)
    assert np.array_equal(with_option.points_2d, without.points_2d)
