"""Initial cameras and points (calib/initialise.py): the linear translations for known rotations."""

from __future__ import annotations

import numpy as np
import pytest

from sc4dgs_ns.calib.initialise import tracks_to_observations, translations_from_rotations
from sc4dgs_ns.calib.metrics import umeyama_sim3
from synthetic_tracks import make_tracks


def _centres(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return -np.einsum("nji,nj->ni", R, t)  # [N, 3]


@pytest.mark.parametrize("noise_px, tolerance", [(0.0, 1e-6), (0.3, 0.01)])
def test_translations_from_rotations_recover_the_trajectory_up_to_scale(noise_px, tolerance):
    """Orbit tracks with the true rotations and focal: the camera centres match the true ones after a similarity
    (relative RMSE under 1e-6 without noise, 1 % with 0.3 px of noise), frame 0 stays at the origin and every point
    lies in front of the cameras that see it."""
    tracks = make_tracks("orbit", num_frames=30, noise_px=noise_px, outlier_fraction=0.0, seed=3)
    obs = tracks_to_observations(tracks.points_2d, tracks.point_ids, tracks.num_points)
    R = tracks.w2c[:, :3, :3]
    t, points = translations_from_rotations(R, tracks.focal_px, tracks.width / 2, tracks.height / 2, obs,
                                            np.ones(len(obs.frame), bool))
    assert np.allclose(t[0], 0.0)
    pred, ref = _centres(R, t), _centres(R, tracks.w2c[:, :3, 3])
    s, Ra, ta = umeyama_sim3(pred, ref)
    aligned = s * pred @ Ra.T + ta
    extent = np.linalg.norm(ref.max(0) - ref.min(0))
    assert np.sqrt(((aligned - ref) ** 2).sum(1).mean()) / extent < tolerance
    assert s > 0 and np.allclose(Ra, np.eye(3), atol=max(10 * tolerance, 1e-6))  # no mirror, no turn: the same sign
    depth = np.einsum("mij,mj->mi", R[obs.frame], points[obs.point])[:, 2] + t[obs.frame, 2]
    assert (depth > 0).all()


def test_translations_from_rotations_ignore_the_sightings_not_kept():
    """Sightings left out by ``keep`` do not pull the solution: 5 % of them moved by 40 px change nothing once
    dropped."""
    tracks = make_tracks("orbit", num_frames=20, noise_px=0.0, outlier_fraction=0.0, seed=5)
    obs = tracks_to_observations(tracks.points_2d, tracks.point_ids, tracks.num_points)
    rng = np.random.default_rng(0)
    bad = rng.random(len(obs.frame)) < 0.05
    obs.uv[bad] += 40.0
    R = tracks.w2c[:, :3, :3]
    t, _ = translations_from_rotations(R, tracks.focal_px, tracks.width / 2, tracks.height / 2, obs, ~bad)
    pred, ref = _centres(R, t), _centres(R, tracks.w2c[:, :3, 3])
    s, Ra, ta = umeyama_sim3(pred, ref)
    assert np.abs(s * pred @ Ra.T + ta - ref).max() < 1e-6 * np.linalg.norm(ref.max(0) - ref.min(0))
