"""Moving-track flags: two-view residuals and reprojection residuals under known cameras separate tracks that move
by themselves from static ones (near or at infinity), for a translating and a rotating camera."""

from __future__ import annotations

import numpy as np
import pytest

from geometry_fixtures import FOCAL, HEIGHT, WIDTH, hand_held_pan, project, tracks
from sc4dgs_ns.masks.tracks import (epipolar_scores, flag_outliers, parallax_inverse_depths, reprojection_scores,
                                    sampson_px, transfer_px)


@pytest.mark.parametrize("translate", [True, False])
def test_epipolar_scores_flag_the_moving_tracks(translate):
    ids, uv, moving, _ = tracks(translate=translate)
    scores = epipolar_scores(ids, uv, ids.shape[1], gap=3)
    flags, threshold = flag_outliers(scores, sigmas=5.0, min_px=0.5)
    assert threshold >= 0.5
    assert flags[moving].mean() >= 0.8  # a few move along their epipolar lines
    assert not flags[~moving].any()


@pytest.mark.parametrize("translate", [True, False])
def test_reprojection_scores_flag_the_moving_tracks_and_keep_far_points(translate):
    ids, uv, moving, w2c = tracks(translate=translate)
    errors = reprojection_scores(ids, uv, ids.shape[1], w2c, FOCAL, WIDTH / 2, HEIGHT / 2)
    assert np.nanmax(errors[~moving]) < 0.2  # 0.05 px noise: static near and far points fit
    flags, threshold = flag_outliers(errors, 5.0, 0.5, reference=~moving)
    assert threshold == 0.5 and not flags[~moving].any()
    assert flags[moving].mean() >= 0.8  # a straight motion may look like a static point at another depth


def test_reprojection_scores_nan_for_a_track_seen_once():
    ids, uv, _, w2c = tracks(num_frames=4)
    ids[1:, 0] = -1
    errors = reprojection_scores(ids, uv, ids.shape[1], w2c, FOCAL, WIDTH / 2, HEIGHT / 2)
    assert np.isnan(errors[0]) and np.isfinite(errors[1:]).all()


def test_two_view_residuals_are_zero_on_their_model():
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 300, (20, 2))
    H = np.array([[1.01, 0.02, 3.0], [-0.01, 0.99, -2.0], [1e-5, 2e-5, 1.0]])
    ah = np.concatenate([a, np.ones((20, 1))], 1) @ H.T
    b = ah[:, :2] / ah[:, 2:]
    assert transfer_px(H, a, b).max() < 1e-9
    F = np.array([[0.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # sideways translation: horizontal epipolar lines
    assert sampson_px(F, a, a + [5.0, 0.0]).max() < 1e-9
    assert np.allclose(sampson_px(F, a, a + [0.0, 3.0]), 3.0 / np.sqrt(2))  # split between the two views



def test_epipolar_scores_survive_an_opencv_estimator_that_fails_an_assertion(monkeypatch):
    """OpenCV's USAC fundamental-matrix fit can fail an internal assertion on a degenerate pair instead of returning
    no model (s26 orbit room cross): the pair then falls back to the homography, and nothing is raised."""
    import cv2

    from sc4dgs_ns.masks import tracks as module

    ids, uv, _, _ = tracks(translate=True)

    def failing(*args, **kwargs):
        raise cv2.error("OpenCV(4.10.0) estimator.cpp:353: error: (-215:Assertion failed) !model.empty()")

    monkeypatch.setattr(module.cv2, "findFundamentalMat", failing)
    assert np.isfinite(epipolar_scores(ids, uv, ids.shape[1], gap=3)).mean() > 0.9
    monkeypatch.setattr(module.cv2, "findHomography", failing)
    assert np.isnan(epipolar_scores(ids, uv, ids.shape[1], gap=3)).all()


def test_parallax_inverse_depths_follow_the_tracks_not_the_calibrated_points():
    """A hand-held pan (4 cm sway) over points 2-8 m ahead: each track's parallax gives its inverse depth within
    15 %, from the cameras alone; a track seen once has none."""
    rng = np.random.default_rng(0)
    w2c = hand_held_pan()
    depth = rng.uniform(2.0, 8.0, 40)
    X = np.stack([rng.uniform(-0.2, 0.2, 40) * depth, rng.uniform(-0.2, 0.2, 40) * depth, depth], 1)
    uv, _ = project(w2c, np.broadcast_to(X, (len(w2c), 40, 3)))
    ids = np.broadcast_to(np.arange(40), (len(w2c), 40)).astype(np.int32).copy()
    ids[1:, 0] = -1
    rho = parallax_inverse_depths(ids, uv, 40, w2c, FOCAL, WIDTH / 2, HEIGHT / 2)
    assert np.isnan(rho[0])
    assert np.allclose(rho[1:], 1 / depth[1:], rtol=0.15), np.abs(rho[1:] * depth[1:] - 1).max()
