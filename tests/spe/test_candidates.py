"""Tests for sc4dgs_ns/spe/candidates.py: edges ∩ gradient maxima, mask and border removal, pixel convention, the
Shi-Tomasi corners that fill a poor frame."""

from __future__ import annotations

import cv2
import numpy as np

from sc4dgs_ns.spe.candidates import dilate_mask, gradient_magnitude, local_maxima, structural_candidates
from spe_fixtures import blob_texture


def test_candidates_are_edge_maxima_in_pixel_centre_convention() -> None:
    rgb = blob_texture(120, 160)
    xy = structural_candidates(rgb, None, 50, 150, window=7, border_px=0)
    assert len(xy) > 50
    assert np.allclose(xy % 1.0, 0.5)  # integer OpenCV index + 0.5
    cols, rows = (xy - 0.5).astype(int).T
    edges = cv2.Canny(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), 50, 150) > 0
    magnitude = gradient_magnitude(rgb)
    assert edges[rows, cols].all()
    for r, c in zip(rows, cols):
        window = magnitude[max(r - 3, 0): r + 4, max(c - 3, 0): c + 4]
        assert magnitude[r, c] >= window.max()


def test_wider_window_keeps_fewer_maxima() -> None:
    values = gradient_magnitude(blob_texture(120, 160))
    counts = [local_maxima(values, w).sum() for w in (3, 7, 15)]
    assert counts[0] > counts[1] > counts[2] > 0


def test_mask_and_border_remove_candidates() -> None:
    rgb = blob_texture(120, 160, seed=1)
    mask = np.zeros((120, 160), dtype=bool)
    mask[30:70, 40:100] = True
    grown = dilate_mask(mask, 5)
    assert grown[30:70, 35:105].all() and not grown[:20].any()
    xy = structural_candidates(rgb, grown, 50, 150, window=7, border_px=10)
    cols, rows = np.floor(xy).astype(int).T
    assert len(xy) > 20
    assert not grown[rows, cols].any()
    assert (xy.min(axis=0) >= 10).all() and (xy[:, 0] < 150).all() and (xy[:, 1] < 110).all()
    unmasked = structural_candidates(rgb, None, 50, 150, window=7, border_px=10)
    assert len(unmasked) > len(xy)


def test_flat_image_has_no_candidates() -> None:
    assert structural_candidates(np.full((50, 60, 3), 90, np.uint8), None, 50, 150, 7, 4).shape == (0, 2)


def test_contrast_thresholds_find_edges_in_a_faint_frame() -> None:
    """A low-contrast, soft frame (a tenth of the contrast) has almost no Canny edges at the fixed thresholds; the
    thresholds relative to its own contrast find about as many candidates as the full-contrast frame."""
    from sc4dgs_ns.spe.candidates import contrast_thresholds

    rgb = blob_texture(120, 160, seed=2)
    faint = (128 + (rgb.astype(np.float32) - 128) * 0.1).astype(np.uint8)
    full = structural_candidates(rgb, None, 50, 150, window=7, border_px=4)
    fixed = structural_candidates(faint, None, 50, 150, window=7, border_px=4)
    low, high = contrast_thresholds(faint, 0.8, 1 / 3)
    assert high < 150 and np.isclose(low, high / 3)
    adaptive = structural_candidates(faint, None, low, high, window=7, border_px=4)
    assert len(fixed) < 0.2 * len(full) and len(adaptive) > 0.5 * len(full)


def test_corners_are_trackable_and_outside_mask_and_border() -> None:
    """Shi-Tomasi corners of a heavily blurred frame (few Canny edges): more than the edge candidates, each
    with a smaller structure-tensor eigenvalue above the quality fraction, none on the mask or the border."""
    from sc4dgs_ns.spe.candidates import corner_candidates

    rgb = cv2.GaussianBlur(blob_texture(72, 96, seed=5), (0, 0), 2.5)
    mask = np.zeros((72, 96), dtype=bool)
    mask[20:50, 30:60] = True
    edges = structural_candidates(rgb, mask, 50, 150, window=5, border_px=4)
    xy = corner_candidates(rgb, mask, 0.05, 11, border_px=4)
    assert len(xy) > 2 * max(len(edges), 1)  # measured 21 vs 7
    assert np.allclose(xy % 1.0, 0.5)
    cols, rows = np.floor(xy).astype(int).T
    assert not mask[rows, cols].any()
    assert (xy.min(axis=0) >= 4).all() and (xy[:, 0] < 92).all() and (xy[:, 1] < 68).all()
    eigen = cv2.cornerMinEigenVal(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY), 11)
    assert (eigen[rows, cols] >= 0.05 * eigen[4:-4, 4:-4][~mask[4:-4, 4:-4]].max() - 1e-9).all()
    assert corner_candidates(np.full((50, 60, 3), 90, np.uint8), None, 0.05, 11, 4).shape == (0, 2)
