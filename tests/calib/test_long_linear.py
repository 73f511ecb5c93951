"""The all-frames adjustment of long videos (conjugate gradients on the implicit reduced camera system): the same
steps as the direct solver, and time that grows about linearly with the frame count when tracks get longer in
frames with it (the same camera path filmed at a higher frame rate)."""

from __future__ import annotations

import time

import numpy as np
from scipy.spatial.transform import Rotation

from sc4dgs_ns.calib.initialise import tracks_to_observations
from sc4dgs_ns.calib.optimise import BundleOptions, Reconstruction, bundle_adjust

from synthetic_tracks import make_tracks


def _perturbed(num_frames: int, per_frame: int, span: tuple[int, int], seed: int = 2):
    st = make_tracks("orbit", num_frames, noise_px=0.2, outlier_fraction=0.0, per_frame=per_frame, span=span,
                     seed=seed)
    obs = tracks_to_observations(st.points_2d, st.point_ids, st.num_points)
    rng = np.random.default_rng(0)
    R = st.w2c[:, :3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.003, (num_frames, 3))).as_matrix()
    t = st.w2c[:, :3, 3] + rng.normal(0, 0.01, (num_frames, 3))
    points = st.points_3d + rng.normal(0, 0.01, st.points_3d.shape)
    return st, obs, Reconstruction(R, t, points, 0.98 * st.focal_px, 0.0, st.width / 2, st.height / 2)


def test_pcg_steps_match_the_direct_solver():
    st, obs, rec = _perturbed(30, 100, (8, 30))
    for options in (BundleOptions(loss="l2", refine_k1=True),
                    BundleOptions(translation_prior=50.0, fixed_frames=(3,), max_iterations=5)):
        direct, report_d = bundle_adjust(rec, obs, options)
        pcg, report_p = bundle_adjust(rec, obs, BundleOptions(**{**options.__dict__, "linear_solver": "pcg",
                                                                  "pcg_rtol": 1e-8, "pcg_max_iterations": 1000}))
        assert report_p.linear_iterations > 0 and report_d.linear_iterations == 0
        assert abs(report_p.cost - report_d.cost) <= 1e-6 * report_d.cost
        assert abs(pcg.focal_px - direct.focal_px) < 1e-4 * direct.focal_px
        assert np.abs(pcg.t - direct.t).max() < 1e-4 and np.abs(pcg.points - direct.points).max() < 1e-4
        assert np.array_equal(pcg.R[3], rec.R[3]) == (3 in options.fixed_frames)
        if not options.translation_prior:
            assert abs(direct.focal_px - st.focal_px) < 0.01 * st.focal_px


def _seconds(num_frames: int, solver: str) -> float:
    """Best of three timings of 4 LM iterations on a clip whose tracks span a fixed share of its frames."""
    _, obs, rec = _perturbed(num_frames, 40, (num_frames // 6, num_frames // 3), seed=5)
    best = np.inf
    for _ in range(3):
        tic = time.perf_counter()
        bundle_adjust(rec, obs, BundleOptions(max_iterations=4, rel_tol=0.0, linear_solver=solver))
        best = min(best, time.perf_counter() - tic)
    return best


def test_pcg_time_grows_linearly_with_the_frame_count():
    _seconds(50, "pcg")  # warm up (imports, caches)
    ratio = _seconds(300, "pcg") / _seconds(150, "pcg")  # twice the frames, tracks twice as long in frames
    assert ratio < 4.0  # 2 to 3 here (conjugate-gradient counts rise towards their cap); direct solver: 14
