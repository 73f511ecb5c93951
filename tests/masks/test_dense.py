"""Dense stage: the background residual of a flow is zero for every static depth in range (translating or rotating
camera) and measures what moves otherwise; the mask clean-up keeps the supported regions and fills holes; regions
that persist from frame to frame are kept, flickering ones are not, and confirmed ones are held through the frames
where they vanish, following them where the weak level still finds them; GrabCut snaps a blurred outline to the
edges; a pair's translation direction is refitted to its flow; a static depth explains a dragged flow's pixels by
their appearance, not a moving patch's."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from geometry_fixtures import planes_video

from sc4dgs_ns.geometry import intrinsics_matrix, make_w2c, pixel_centres
from sc4dgs_ns.masks.config import MaskEstimatorConfig
from sc4dgs_ns.masks.dense import (background_residual_px, brightness_gain, candidate_regions, carry_regions,
                                   clean_mask, combine_gaps, depth_consistency_px, drop_static_explained, fill_holes,
                                   flow_upsample_factor, hold_masks, joint_static_photometric_error, pair_flow,
                                   persistent_regions, refine_boundary, refit_translation_direction,
                                   regions_standing_out, shrink_flow, static_photometric_error,
                                   window_abs_difference, window_patches, warp_by_flow)

H, W, F = 60, 80, 70.0
K = intrinsics_matrix(F, F, W / 2, H / 2)


def _rotation_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _exact_flow(depth: np.ndarray, w2c_j: np.ndarray) -> np.ndarray:
    """Flow [H, W, 2] of static points at ``depth`` [H, W] seen by camera i = identity, then camera j."""
    uv = pixel_centres(H, W).reshape(-1, 2)
    rays = np.concatenate([uv, np.ones((len(uv), 1))], 1) @ np.linalg.inv(K).T
    X = rays * depth.reshape(-1, 1)
    cam = X @ w2c_j[:3, :3].T + w2c_j[:3, 3]
    proj = cam[:, :2] / cam[:, 2:] * F + K[:2, 2]
    return (proj - uv).reshape(H, W, 2)


@pytest.mark.parametrize("translation", [np.array([0.3, 0.05, 0.1]), np.zeros(3)])
def test_static_flow_has_no_residual_and_motion_does(translation):
    rng = np.random.default_rng(0)
    depth = rng.uniform(2.0, 5.0, (H, W))
    w2c_j = make_w2c(_rotation_y(0.05), translation)
    flow = _exact_flow(depth, w2c_j)
    residual = background_residual_px(flow, np.eye(4), w2c_j, K, max_inverse_depth=1.0 / 1.5)
    assert residual.max() < 1e-6
    moved = flow.copy()
    moved[20:30, 30:40] += [0.0, 4.0]  # a patch moving down by 4 px (across the horizontal epipolar lines)
    residual = background_residual_px(moved, np.eye(4), w2c_j, K, max_inverse_depth=1.0 / 1.5)
    assert residual[:20].max() < 1e-6
    assert residual[20:30, 30:40].min() > 3.0


def test_points_nearer_than_the_static_range_are_moving():
    w2c_j = make_w2c(np.eye(3), np.array([0.3, 0.0, 0.0]))
    flow = _exact_flow(np.full((H, W), 0.5), w2c_j)  # 0.5 m: nearer than the nearest static 1.5 m
    residual = background_residual_px(flow, np.eye(4), w2c_j, K, max_inverse_depth=1.0 / 1.5)
    assert residual.min() > 0.3 * F * (1 / 0.5 - 1 / 1.5) - 1e-6  # the parallax beyond the allowed one


def test_depth_consistency_is_zero_for_static_points_and_finds_motion_along_the_epipolar_lines():
    rng = np.random.default_rng(1)
    depth = rng.uniform(2.0, 5.0, (H, W))
    after = make_w2c(_rotation_y(0.03), np.array([0.2, 0.02, 0.05]))  # camera a, then camera b on the other side
    before = make_w2c(_rotation_y(-0.03), np.array([-0.2, -0.01, -0.03]))
    flow_a, flow_b = _exact_flow(depth, after), _exact_flow(depth, before)
    assert depth_consistency_px(flow_a, after, flow_b, before, K, 1.0 / 1.5)[0].max() < 1e-6
    # a calibration that got camera b's translation length half right: the ratio is refitted and nothing is off
    half = make_w2c(before[:3, :3], 0.5 * before[:3, 3])
    consistency, ratio = depth_consistency_px(flow_a, after, flow_b, half, K, 1.0)
    assert abs(ratio - 2.0) < 1e-6 and consistency.max() < 1e-6
    # a patch whose parallax is 1.5 x a static point's towards a and 0.5 x towards b (it moves along the epipolar
    # lines, faster after frame i than before): each pair alone explains it by some static depth, both by none
    moved_a, moved_b = flow_a.copy(), flow_b.copy()
    moved_a[20:30, 30:40] = _exact_flow(depth, make_w2c(after[:3, :3], 1.5 * after[:3, 3]))[20:30, 30:40]
    moved_b[20:30, 30:40] = _exact_flow(depth, make_w2c(before[:3, :3], 0.5 * before[:3, 3]))[20:30, 30:40]
    for flow, pose in ((moved_a, after), (moved_b, before)):
        assert background_residual_px(flow, np.eye(4), pose, K, 1.0)[20:30, 30:40].max() < 1e-6
    consistency, _ = depth_consistency_px(moved_a, after, moved_b, before, K, 1.0)
    assert consistency[:20].max() < 1e-6
    assert consistency[20:30, 30:40].min() > 0.5 * F * 0.2 / depth.max()  # half a static point's parallax to b


def test_fill_holes_and_clean_mask():
    ring = np.zeros((H, W), bool)
    ring[10:30, 10:30] = True
    ring[15:25, 15:25] = False
    assert fill_holes(ring)[15:25, 15:25].all() and fill_holes(ring).sum() == 400
    residual = np.zeros((H, W))
    residual[10:20, 10:20] = 2.0  # seeded, weak
    residual[40:50, 10:20] = 2.0  # unseeded, weak: dropped
    residual[40:55, 50:70] = 5.0  # unseeded, strong and large: kept
    residual[20:24, 10:20] = 0.8  # above the weak fraction, connected to the seeded region: grown into
    residual[2, 2] = 9.0  # a speck: opened away
    known = np.ones((H, W), bool)
    mask = clean_mask(residual, known, 1.0, 0.6, np.array([[15.5, 15.5]]), min_area_px=100, grow_px=6)
    assert mask[10:24, 10:20].all() and mask[40:55, 50:70].all()
    assert not mask[40:50, 10:20].any() and not mask[2, 2]
    assert mask.sum() == 14 * 10 + 15 * 20


def test_warp_by_flow_moves_a_mask_with_the_flow():
    mask = np.zeros((H, W), np.float32)
    mask[20:30, 20:30] = 1
    flow = np.zeros((H, W, 2), np.float32)
    flow[..., 0] = 5.0  # frame j content is 5 px to the right of frame i's
    seen_from_i = warp_by_flow(mask, flow)
    assert seen_from_i[20:30, 15:25].min() == 1 and seen_from_i.sum() == mask.sum()


def test_warp_by_flow_nearest_keeps_labels_and_zeroes_outside():
    """Nearest sampling with a constant border (labels): a 0.4 px shift keeps the labels whole and what lands
    outside frame j is 0; bilinear with the replicated border blends and repeats the last column."""
    labels = np.zeros((H, W), np.float32)
    labels[20:30, 20:30], labels[:, -3:] = 2, 3
    flow = np.zeros((H, W, 2), np.float32)
    flow[..., 0] = 2.4
    nearest = warp_by_flow(labels, flow, cv2.INTER_NEAREST, cv2.BORDER_CONSTANT)
    assert set(np.unique(nearest)) == {0, 2, 3}
    assert (nearest[20:30, 18:28] == 2).all() and (nearest == 2).sum() == 100
    assert (nearest[:, -2:] == 0).all() and (nearest[:, -5:-2] == 3).all()
    bilinear = warp_by_flow(labels, flow)
    assert (bilinear[:, -2:] == 3).all() and abs(bilinear[25, 17] - 0.8) <= 1 / 32  # remap weights in 1/32 steps


def test_candidate_regions_need_area_and_a_high_median():
    scaled = np.zeros((H, W), np.float32)
    scaled[5:25, 5:25] = 2.0  # large, median 2: a candidate
    scaled[35:55, 5:25] = 1.2  # large, median 1.2: below the median required
    scaled[40:43, 60:63] = 9.0  # strong but small
    out = candidate_regions(scaled, np.ones((H, W), bool), min_area_px=50, min_median=1.5)
    assert out[5:25, 5:25].all() and out.sum() == 400


def test_persistent_regions_keep_what_moves_on_and_drop_flicker():
    """A blob moving 2 px per frame is a candidate in every frame (and the flow carries it): kept in each frame; a
    blob in one frame only is dropped."""
    n, step = 7, 2
    scaled = np.zeros((n, H, W), np.float32)
    for i in range(n):
        scaled[i, 20:32, 10 + 2 * i: 22 + 2 * i] = 3.0
    scaled[3, 45:57, 50:62] = 3.0  # flicker

    def flow(i: int, j: int) -> np.ndarray:
        out = np.zeros((H, W, 2), np.float32)
        out[..., 0] = 2.0 * (j - i)
        return out

    config = MaskEstimatorConfig()
    out = persistent_regions(scaled, np.ones((n, H, W), bool), [step, 2 * step], flow, config, H * W)
    assert all(out[i, 20:32, 10 + 2 * i: 22 + 2 * i].all() for i in range(n))
    assert not out[3, 45:57, 50:62].any()
    off = persistent_regions(scaled, np.ones((n, H, W), bool), [step], flow,
                             MaskEstimatorConfig(persistence_fraction=0.0), H * W)
    assert not off.any()


@pytest.mark.parametrize("change", [0.8, 1.2])
def test_brightness_gain_undoes_a_lighting_change_before_the_flow(change):
    """A smooth texture moved by (2, 1) px and made ``change`` x as bright: the gain read from the flow without it
    is 1 / change (2 %), and the flow with it is closer to the true motion (measured with the default
    full-resolution flow: 0.011-0.015 px mean error vs 0.12-0.14 px without; half resolution: 0.024 vs 0.051-0.055)."""
    rng = np.random.default_rng(0)
    big = cv2.GaussianBlur(rng.uniform(0, 255, (H + 20, W + 20)).astype(np.float32), (0, 0), 3)
    big = (big - big.min()) / (big.max() - big.min()) * 200 + 30
    grey_i = big[10:10 + H, 10:10 + W].astype(np.uint8)
    grey_j = np.clip(big[9:9 + H, 8:8 + W] * change, 0, 255).astype(np.uint8)  # frame i's content at +(2, 1)
    flow, reliable = pair_flow(grey_i, grey_j, None, 1.0)
    gain = brightness_gain(grey_i, grey_j, flow, reliable)
    assert gain == pytest.approx(1 / change, rel=0.02)
    compensated, _ = pair_flow(grey_i, grey_j, None, 1.0, gain)
    errors = [np.linalg.norm(f - np.array([2.0, 1.0]), axis=-1)[5:-5, 5:-5].mean() for f in (flow, compensated)]
    assert errors[1] < 0.7 * errors[0]
    assert brightness_gain(grey_i, grey_j, flow, np.zeros((H, W), bool)) == 1.0  # nothing reliable: no gain


def _bar_frames(bar_px: int, bar_sigma: float, bar_shift: int) -> tuple[np.ndarray, np.ndarray]:
    """Two ``[H, W]`` uint8 frames of a smooth background texture moving 1 px right and, at column 30 of the first,
    a ``bar_px`` wide textured bar (blurred by ``bar_sigma``) moving ``bar_shift`` px right."""
    rng = np.random.default_rng(0)

    def texture(shape, sigma):
        t = cv2.GaussianBlur(rng.uniform(0, 255, shape).astype(np.float32), (0, 0), sigma)
        return cv2.normalize(t, None, 20, 235, cv2.NORM_MINMAX)

    background, bar = texture((H, W + 20), 2.0), texture((H, bar_px), bar_sigma)

    def frame(background_shift: int, bar_x: int) -> np.ndarray:
        image = background[:, 10 - background_shift: 10 - background_shift + W].copy()
        image[:, bar_x: bar_x + bar_px] = bar
        return image.astype(np.uint8)

    return frame(0, 30), frame(1, 30 + bar_shift)


def test_full_resolution_flow_keeps_a_thin_bar_apart_from_the_background():
    """An 8 px textured bar moving 4 px in front of a background moving 1 px (the distant layout's near pole, where
    the half-resolution flow drags the bar towards the background: RESULTS, issue 10). At ``finest_scale`` 0 the
    bar's flow is much closer to its motion, and the background's stays exact at both."""
    grey_i, grey_j = _bar_frames(8, 1.5, 4)  # background +1 px, bar +4 px
    bar_error, background_error = {}, {}
    for scale in (1, 0):
        flow, _ = pair_flow(grey_i, grey_j, None, 1.0, finest_scale=scale)
        bar_error[scale] = float(np.median(np.abs(flow[5:-5, 31:37, 0] - 4.0)))
        background_error[scale] = float(np.median(np.abs(flow[5:-5, 55:W - 5, 0] - 1.0)))
    assert bar_error[0] < 0.25 * bar_error[1] and bar_error[1] > 0.3  # measured 0.06 px against 0.49 px
    assert max(background_error.values()) < 0.05


def test_upsampled_flow_follows_a_bar_thinner_than_the_flow_patches():
    """A 4 px bar moving 3 px before a background moving 1 px: at the frames' size DIS's 8 px patches mix the bar
    with the background (measured 0.16 px median error on the bar's inner columns); on frames enlarged 2x (then
    averaged back) the bar's flow is 0.024 px off, and the background stays exact."""
    grey_i, grey_j = _bar_frames(4, 1.0, 3)
    bar_error, background_error = {}, {}
    for upsample in (1, 2):
        flow, _ = pair_flow(grey_i, grey_j, None, 1.0, upsample=upsample)
        assert flow.shape == (H, W, 2)
        bar_error[upsample] = float(np.median(np.abs(flow[5:-5, 31:33, 0] - 3.0)))
        background_error[upsample] = float(np.median(np.abs(flow[5:-5, 55:W - 5, 0] - 1.0)))
    assert bar_error[2] < 0.4 * bar_error[1] and bar_error[1] > 0.1
    assert max(background_error.values()) < 0.02


def test_flow_upsample_factor_is_the_smallest_integer_reaching_the_long_side():
    sizes = ((120, 160), (180, 240), (240, 320), (72, 96), (360, 479), (270, 480), (480, 854))
    assert [flow_upsample_factor(h, w, 480) for h, w in sizes] == [3, 2, 2, 5, 2, 1, 1]
    assert flow_upsample_factor(120, 160, 0) == 1


@pytest.mark.parametrize("factor", [2, 3, 5])
def test_shrink_flow_maps_pixel_centres(factor):
    """A zoom about the centre, flow(x) = 0.1 (x - c) in pixels of the frame: sampled at the enlarged frame's pixel
    centres (in its own pixels, factor x as large) and shrunk back, it is the frame's flow at its pixel centres; a
    corner-aligned mapping would be off by (factor - 1) / 2 enlarged pixels."""
    h, w = 12, 16
    centre = np.array([w / 2, h / 2])

    def zoom_flow(rows: int, cols: int, scale: int) -> np.ndarray:
        x, y = np.meshgrid((np.arange(cols) + 0.5) / scale, (np.arange(rows) + 0.5) / scale)  # frame pixels
        return (0.1 * scale * (np.stack([x, y], -1) - centre)).astype(np.float32)

    shrunk = shrink_flow(zoom_flow(h * factor, w * factor, factor), factor)
    assert shrunk.shape == (h, w, 2)
    assert np.abs(shrunk - zoom_flow(h, w, 1)).max() < 1e-5


def test_refine_boundary_snaps_a_blurred_mask_to_the_object():
    """A red disc on a striped background; masks 2 px too large or too small (as the flow blurs an outline, less
    than half the band): GrabCut brings them back to the disc."""
    rng = np.random.default_rng(0)
    rgb = np.where((np.arange(W) // 8 % 2)[None, :, None] == 0, [40, 120, 200], [60, 180, 90]).astype(np.uint8)
    rgb = np.repeat(rgb, H, 0)
    rgb = np.clip(rgb + rng.normal(0, 4, rgb.shape), 0, 255).astype(np.uint8)
    rows, cols = np.mgrid[:H, :W]
    radius = np.hypot(rows - 30, cols - 40)
    disc = radius <= 12
    rgb[disc] = [220, 40, 40]
    for blurred in (radius <= 14, radius <= 10):
        refined = refine_boundary(rgb, blurred, band_px=5)
        assert (blurred & disc).sum() / (blurred | disc).sum() < 0.75
        assert (refined & disc).sum() / (refined | disc).sum() > 0.97
    assert not refine_boundary(rgb, np.zeros((H, W), bool), band_px=5).any()


def test_refine_boundary_leaves_the_pixels_shown_static_outside():
    """A red disc moving in front of a red static box it touches: GrabCut, judging by colour, takes the box in
    with the disc; told that the box's pixels are static (a flow that follows the static background there), it
    snaps to the disc alone, which it still fills from a mask 2 px too small."""
    rgb = np.repeat(np.where((np.arange(W) // 8 % 2)[None, :, None] == 0, [40, 120, 200], [60, 180, 90])
                    .astype(np.uint8), H, 0)
    rows, cols = np.mgrid[:H, :W]
    radius = np.hypot(rows - 30, cols - 40)
    disc = radius <= 12
    box = (rows >= 22) & (rows < 38) & (cols >= 50) & (cols < 60) & ~disc
    rgb[disc | box] = [220, 40, 40]
    mask = radius <= 10
    taken = refine_boundary(rgb, mask, band_px=12)
    assert (taken & box).sum() > 0.5 * box.sum()
    refined = refine_boundary(rgb, mask, band_px=12, static=box)
    assert not (refined & box).any()
    assert (refined & disc).sum() / (refined | disc).sum() > 0.93


def test_refine_boundary_does_not_depend_on_what_ran_before():
    """GrabCut's k-means draws from OpenCV's shared RNG: on colour noise, where its start matters, the same call
    gives the same mask after other OpenCV work moved the RNG on."""
    rgb = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
    rows, cols = np.mgrid[:H, :W]
    mask = np.hypot(rows - 30, cols - 40) <= 14
    first = refine_boundary(rgb, mask, band_px=5)
    cv2.randu(np.zeros((64, 64), np.float32), 0, 1)
    np.testing.assert_array_equal(refine_boundary(rgb, mask, band_px=5), first)


def test_hold_masks_carries_a_confirmed_region_for_a_while():
    """A blob moving 1 px per frame is found on frames 0-3 only (confirmed there) and an unconfirmed speck on frame
    1: the blob is carried on through frames 4.. 4 + hold_frames - 1 along the flow, the speck is not."""
    n, gap, hold = 12, 2, 4
    raw = np.zeros((n, H, W), bool)
    for i in range(4):
        raw[i, 20:30, 10 + i: 20 + i] = True
    raw[1, 50:53, 60:63] = True
    persistent = np.zeros_like(raw)
    persistent[:4, 25, 15:18] = True

    def flow(i: int, j: int) -> np.ndarray:
        out = np.zeros((H, W, 2), np.float32)
        out[..., 0] = float(j - i)
        return out

    out = hold_masks(raw, persistent, flow, gap, hold)
    assert (out[:4] == raw[:4]).all()
    for i in range(4, 4 + hold):
        assert out[i, 20:30, 10 + i: 20 + i].all() and out[i].sum() == 100
    assert not out[4 + hold:].any()
    assert not hold_masks(raw, np.zeros_like(raw), flow, gap, hold)[4:].any()


def test_hold_masks_keeps_a_region_while_flagged_tracks_mark_it():
    """The same blob, found on frames 0-3 only: with a flagged track's sightings on it (frames 4-9), it is held
    through those frames and hold_frames more; without them, hold_frames only."""
    n, gap, hold = 16, 1, 3
    raw = np.zeros((n, H, W), bool)
    for i in range(4):
        raw[i, 20:30, 10 + i: 20 + i] = True
    persistent = raw.copy()
    backing = np.zeros_like(raw)
    for i in range(4, 10):
        backing[i, 25, 15 + i] = True

    def flow(i: int, j: int) -> np.ndarray:
        out = np.zeros((H, W, 2), np.float32)
        out[..., 0] = float(j - i)
        return out

    held = hold_masks(raw, persistent, flow, gap, hold, backing=backing)
    assert all(held[i, 20:30, 10 + i: 20 + i].all() and held[i].sum() == 100 for i in range(4, 10 + hold))
    assert not held[10 + hold:].any()
    assert not hold_masks(raw, persistent, flow, gap, hold)[4 + hold:].any()


def test_hold_masks_leaves_no_trail_behind_a_region_found_again():
    """A blob found on every frame, moving 2 px per frame while the flow (the background's) is zero: each frame's
    mask is that frame's blob, not the union of the blob's past positions carried along."""
    n, gap, hold = 8, 1, 6
    raw = np.zeros((n, H, W), bool)
    for i in range(n):
        raw[i, 20:30, 10 + 2 * i: 20 + 2 * i] = True
    out = hold_masks(raw, raw.copy(), lambda i, j: np.zeros((H, W, 2), np.float32), gap, hold,
                     backing=raw.copy())
    assert (out == raw).all()


def test_hold_masks_backing_does_not_keep_a_trail_where_the_object_is_found():
    """A blob confirmed whole on frame 0, then found only by its leading 4 columns as it moves 2 px per frame
    (the flow, the background's, is zero), with a flagged track on it throughout: the track keeps the found object,
    not the carried old positions behind it, so the mask stays near the blob's size instead of growing a trail."""
    n, gap, hold = 12, 1, 3
    raw = np.zeros((n, H, W), bool)
    backing = np.zeros_like(raw)
    raw[0, 20:30, 10:20] = True
    for i in range(1, n):
        raw[i, 20:30, 16 + 2 * i: 20 + 2 * i] = True
    for i in range(n):
        backing[i, 25, 15 + 2 * i] = True
    out = hold_masks(raw, raw.copy(), lambda i, j: np.zeros((H, W, 2), np.float32), gap, hold, backing=backing)
    assert max(m.sum() for m in out) <= 10 * (10 + 2 * (hold + 1))  # the first blob, carried for hold frames
    assert out[-1].sum() <= 10 * (4 + 2 * (hold + 1))
    assert all((out[i] >= raw[i]).all() for i in range(n))


def _dragged_flow(i: int, j: int) -> np.ndarray:
    """Flow [H, W, 2] from frame i to frame j of a 10 x 10 blob at rows 20-29, columns 10 + k .. 19 + k on frame k
    (1 px per frame) before a static background, as a smoothing flow gives it: the blob's motion on its inner
    pixels, the background's (zero) on a 2-px band along its outline."""
    out = np.zeros((H, W, 2), np.float32)
    out[22:28, 12 + i: 18 + i, 0] = float(j - i)
    return out


def test_carry_regions_moves_a_region_as_one_piece():
    """Carried pixel by pixel along the dragged flow, the blob of frame 5 stays where it was on frame 6 (the outline
    follows the background); as one piece it lands exactly on the blob of frame 6, each pixel's age moved along."""
    held = np.zeros((H, W), bool)
    held[20:30, 15:25] = True
    age = np.where(held, 3.0, np.inf).astype(np.float32)
    age[20, 15] = 1.0
    flow = _dragged_flow(6, 5)
    moved, moved_age = carry_regions(held, age, flow)
    expected = np.zeros((H, W), bool)
    expected[20:30, 16:26] = True
    assert (moved == expected).all()
    expected_age = np.where(expected, 3.0, np.inf)
    expected_age[20, 16] = 1.0
    assert (moved_age == expected_age).all()
    assert ((warp_by_flow(held.astype(np.float32), flow) >= 0.5) == held).all()


def test_hold_masks_keeps_a_slow_region_while_the_weak_level_finds_it():
    """The blob, found on frames 0-3 only, moves on at half the threshold (a static background at 0.02, a far speck
    at 0.5 that no region reaches): with a weak level of 0.3 it is held in the blob's outline through every frame,
    past hold_frames; with no weak level or one above the blob's residual, for hold_frames only."""
    n, gap, hold = 16, 1, 3
    blob = np.zeros((n, H, W), bool)
    for i in range(n):
        blob[i, 20:30, 10 + i: 20 + i] = True
    raw = blob.copy()
    raw[4:] = False
    residual = np.where(blob, 0.5, 0.02).astype(np.float32)
    residual[:, 50:53, 60:63] = 0.5

    def flow(i: int, j: int) -> np.ndarray:
        return _dragged_flow(i, j)

    held = hold_masks(raw, raw.copy(), flow, gap, hold, residual=residual, weak_fraction=0.3)
    assert (held == blob).all()
    for weak in (0.0, 0.6):
        short = hold_masks(raw, raw.copy(), flow, gap, hold, residual=residual, weak_fraction=weak)
        assert (short[:4 + hold] == blob[:4 + hold]).all()
        assert not short[4 + hold:].any()


def test_regions_standing_out_need_the_level_and_a_quiet_surround():
    """Three regions at half the threshold: one on a quiet background (0.05 around it) stands out; one whose surround
    is raised too (0.3, a flow error spreading along an occlusion edge) does not at a contrast of 4, but does at 1;
    one on a quiet background below the level (0.2) does not."""
    values = np.full((H, W), 0.05, np.float32)
    mask = np.zeros((H, W), bool)
    mask[10:20, 10:20] = True
    values[10:20, 10:20] = 0.5
    mask[10:20, 50:60] = True
    values[5:25, 45:65] = 0.3
    values[10:20, 50:60] = 0.5
    mask[40:50, 30:40] = True
    values[40:50, 30:40] = 0.2
    known = np.ones((H, W), bool)
    out = regions_standing_out(mask, values, known, level=0.3, contrast=4.0, ring_px=6)
    assert out[10:20, 10:20].all() and out.sum() == 100
    loose = regions_standing_out(mask, values, known, level=0.3, contrast=1.0, ring_px=6)
    assert loose[10:20, 50:60].all() and loose.sum() == 200


def test_regions_standing_out_judge_by_the_reliable_surround_only():
    """Unreliable pixels (residual 0, not known) are not a quiet surround: a region at half the threshold whose
    reliable surround is raised (0.3) while the rest of it is occluded does not stand out; one with no reliable
    surround at all stands out only with a median of contrast x level (1.5 here, not 0.5); with every pixel known,
    the zeros would have made both stand out."""
    values = np.full((H, W), 0.05, np.float32)
    known = np.ones((H, W), bool)
    mask = np.zeros((H, W), bool)
    mask[10:20, 10:20] = True  # raised surround on the left, occluded on the right
    values[5:25, 5:25] = 0.3
    values[5:25, 15:25] = 0.0
    known[5:25, 15:25] = False
    values[10:20, 10:20] = 0.5
    mask[10:20, 50:60] = True  # no reliable surround, a weak median
    values[4:26, 44:66], known[4:26, 44:66] = 0.0, False
    values[10:20, 50:60] = 0.5
    mask[35:45, 20:30] = True  # no reliable surround, a strong median
    values[29:51, 14:36], known[29:51, 14:36] = 0.0, False
    values[35:45, 20:30] = 1.5
    out = regions_standing_out(mask, values, known, level=0.3, contrast=4.0, ring_px=6)
    assert out[35:45, 20:30].all() and out.sum() == 100
    assert regions_standing_out(mask, values, np.ones((H, W), bool), level=0.3, contrast=4.0, ring_px=6).sum() == 300


def test_combine_gaps_believes_a_long_gap_only_as_far_as_the_shorter_one_supports_it():
    """A slow object's residual doubling with the gap counts in full; a flow failure at the longest gap alone does
    not count; the cap compounds over the gaps."""
    slow = np.array([0.4, 0.8, 1.6]).reshape(3, 1, 1)
    assert combine_gaps(slow, 2.5)[0, 0] == pytest.approx(1.6)
    failure = np.array([0.1, 0.1, 5.0]).reshape(3, 1, 1)
    assert combine_gaps(failure, 2.5)[0, 0] == pytest.approx(0.25)
    jumps = np.array([0.1, 9.0, 9.0]).reshape(3, 1, 1)
    assert combine_gaps(jumps, 2.0)[0, 0] == pytest.approx(0.4)
    assert combine_gaps(np.array([3.0, 0.0, 0.0]).reshape(3, 1, 1), 2.5)[0, 0] == pytest.approx(3.0)
    unjudged = np.array([0.0, 4.0, 8.0]).reshape(3, 1, 1)  # unreliable at the shortest gap: mostly disocclusion
    assert combine_gaps(unjudged, 2.5)[0, 0] == 0.0


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_refit_translation_direction_recovers_it():
    """A far background (the rows above 40) and a near floor (below), a patch moving on its own, and a calibration
    whose translation direction is 15 degrees off: the refit brings it within 1 degree, keeps its length, and a
    rotation-only pose (no translation) is returned as it is."""
    depth = np.full((H, W), 1e4)
    depth[40:] = 2.5 + 0.02 * np.arange(W)[None]  # near content on the bottom third
    translation = np.array([0.3, 0.02, 0.05])
    w2c_j = make_w2c(_rotation_y(0.03), translation)
    flow = _exact_flow(depth, w2c_j)
    flow[45:55, 10:20] += [0.0, 3.0]  # moving on its own
    tilt = np.array([[np.cos(0.26), 0, np.sin(0.26)], [0, 1, 0], [-np.sin(0.26), 0, np.cos(0.26)]])
    calibrated = make_w2c(_rotation_y(0.03), tilt @ translation)
    assert _angle_deg(calibrated[:3, 3], translation) > 14
    refit = refit_translation_direction(flow, np.ones((H, W), bool), np.eye(4), calibrated, K)
    assert _angle_deg(refit[:3, 3], translation) < 1.0
    assert np.isclose(np.linalg.norm(refit[:3, 3]), np.linalg.norm(translation))
    rotation_only = make_w2c(_rotation_y(0.03), np.zeros(3))
    assert np.array_equal(refit_translation_direction(flow, np.ones((H, W), bool), np.eye(4), rotation_only, K),
                          rotation_only)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_second_pass_refits_the_translation_without_a_large_mover(seed):
    """A camera translating sideways before a far wall, a near static slab and a larger square moving down on its
    own: the square's flow fits a translation direction of its own, and the refit of each pair's direction to the
    whole flow follows it, so the slab is marked moving and the square only in part. A second pass, refitting
    without the pixels the first one marked, finds the slab static and the square whole (measured: slab 0.84-0.89
    -> 0.001, square IoU 0.50-0.57 -> 0.85-0.88 over these seeds). Where the first pass misses the square
    altogether (a larger one, 2.0-2.4 m), the second cannot help, which is not tested here. Measured with the flow at
    the frames' own 96 px (``flow_min_long_side_px`` 0); on the frames enlarged as by default, the flow alone keeps
    the refit off the square and the first pass is already right, which is checked too."""
    from dataclasses import replace

    from sc4dgs_ns.masks.dense import densify_masks

    video = planes_video(mover_step=0.1, mover_size_m=1.8, seed=seed)
    n = len(video["rgb"])
    args = (video["rgb"], video["w2c"], video["K"], np.full(n, 1.5 / video["near_depth"]), [np.zeros((0, 2))] * n)
    slab, mover = video["slab_masks"], video["mover_masks"]

    def scores(passes: int, min_long_side_px: int = 0) -> tuple[float, float]:
        masks, stats, _ = densify_masks(*args, replace(MaskEstimatorConfig(), refit_exclusion_passes=passes,
                                                       flow_min_long_side_px=min_long_side_px))
        assert stats["dense_passes"] == 1 + passes
        return (masks & slab).sum() / slab.sum(), (masks & mover).sum() / (masks | mover).sum()

    slab_one, mover_one = scores(0)
    assert mover.mean() > 0.15 and slab_one > 0.8 and mover_one < 0.7, (mover.mean(), slab_one, mover_one)
    slab_two, mover_two = scores(1)
    assert slab_two < 0.05 and mover_two > 0.8, (slab_two, mover_two)
    slab_enlarged, mover_enlarged = scores(0, MaskEstimatorConfig().flow_min_long_side_px)
    assert slab_enlarged < 0.05 and mover_enlarged > 0.8, (slab_enlarged, mover_enlarged)
    assert densify_masks(*args, replace(MaskEstimatorConfig(), refit_translation=False))[1]["dense_passes"] == 1


def test_a_static_depth_explains_a_dragged_flow_but_not_a_moving_patch():
    """Camera j 0.3 m to the side of a textured wall 3 m away (a 7 px shift). Where the flow is wrong (dragged 3 px
    down, as at an occlusion edge) a static depth matches frame j far better than the flow does; on a patch that
    really moved 4 px down the flow matches and no static depth comes close."""
    import cv2

    rng = np.random.default_rng(0)
    grey_i = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 1.5) * 3 - 255
    grey_j = np.roll(grey_i, 7, axis=1)  # the wall: content moves 7 px right (F 70 px x 0.3 m / 3 m)
    grey_j[30:40, 40:50] = grey_i[26:36, 33:43]  # a patch moving 4 px down on top of that
    w2c_j = make_w2c(np.eye(3), np.array([0.3, 0.0, 0.0]))
    flow = np.zeros((H, W, 2))
    flow[..., 0] = 7.0
    flow[26:36, 33:43] = [7.0, 4.0]  # the moving patch, flow right
    flow[10:20, 20:30] = [7.0, 3.0]  # dragged flow, wrong
    dragged, moving = (np.stack(np.meshgrid(np.arange(c0, c0 + 6), np.arange(r0, r0 + 6)), -1).reshape(-1, 2)
                       for r0, c0 in ((12, 22), (28, 35)))  # their inner pixels [P, 2] (column, row)
    for pixels, static_fits in ((dragged, True), (moving, False)):
        patches = window_patches(grey_i, pixels, 5)
        by_flow = window_abs_difference(patches, grey_j, pixels + 0.5 + flow[pixels[:, 1], pixels[:, 0]])
        by_static = static_photometric_error(patches, grey_j, pixels, np.eye(4), w2c_j, K, 1 / 1.5)
        if static_fits:
            assert np.median(by_static) < 1.0 and (by_static + 0.5 < by_flow).mean() > 0.95
        else:
            assert np.median(by_flow) < 1.0 and (by_static > by_flow + 5.0).mean() > 0.95


def test_one_static_depth_explains_a_dragged_flow_in_both_frames_but_not_a_patch_moving_along_the_lines():
    """A textured wall 3 m away, camera a 0.3 m to one side (content 7 px right), camera b 0.3 m to the other (7 px
    left). A flow dragged 3 px along the epipolar line towards a (as at an occlusion edge) and a patch that moved
    3 px along it between frame i and frame a (its flows right) both miss one static depth by about 3 px; the wall's
    depth matches both frames of the dragged pixels better than the flows do (sampled about every pixel, so not
    exactly), and no depth lands on the patch in both frames."""
    import cv2

    max_inverse_depth = 0.66  # the 14 samples along the 13.9 px segment pass 0.07 px from the wall's 7 px
    rng = np.random.default_rng(2)
    grey_i = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 1.5) * 3 - 255
    grey_a, grey_b = np.roll(grey_i, 7, axis=1), np.roll(grey_i, -7, axis=1)
    grey_a[28:38, 45:55] = grey_i[28:38, 35:45]  # the patch: 10 px right in frame a, where the wall moves 7
    rel_a, rel_b = make_w2c(np.eye(3), np.array([0.3, 0.0, 0.0])), make_w2c(np.eye(3), np.array([-0.3, 0.0, 0.0]))
    flow_a, flow_b = np.zeros((H, W, 2)), np.zeros((H, W, 2))
    flow_a[..., 0], flow_b[..., 0] = 7.0, -7.0
    flow_a[28:38, 35:45, 0] = 10.0  # the moving patch (right)
    flow_a[8:18, 15:25, 0] = 10.0  # dragged (wrong)
    consistency, ratio = depth_consistency_px(flow_a, rel_a, flow_b, rel_b, K, max_inverse_depth)
    assert abs(ratio - 1.0) < 1e-6
    dragged, moving = (np.stack(np.meshgrid(np.arange(c0, c0 + 6), np.arange(r0, r0 + 6)), -1).reshape(-1, 2)
                       for r0, c0 in ((10, 17), (30, 37)))  # their inner pixels [P, 2] (column, row)
    for pixels, static_fits in ((dragged, True), (moving, False)):
        rows, cols = pixels[:, 1], pixels[:, 0]
        assert consistency[rows, cols].min() > 1.0
        patches = window_patches(grey_i, pixels, 5)
        by_flows = 0.5 * (window_abs_difference(patches, grey_a, pixels + 0.5 + flow_a[rows, cols])
                          + window_abs_difference(patches, grey_b, pixels + 0.5 + flow_b[rows, cols]))
        by_static = joint_static_photometric_error(patches, grey_a, grey_b, pixels, rel_a, rel_b, ratio, K,
                                                   max_inverse_depth)
        ratio_kept = MaskEstimatorConfig().consistency_match_ratio  # the consistency is believed above it
        if static_fits:
            assert (by_static < 0.5 * by_flows).all()
        else:
            assert np.median(by_flows) < 1.0 and (by_static > ratio_kept * by_flows + 3.0).mean() > 0.95


def test_drop_static_explained_drops_a_region_a_static_depth_explains_and_keeps_the_other():
    """Two regions above the weak level: in the left one a static depth explains 40 % of the tests better than
    the flow (a wrong flow), in the right one 10 % (a moving object the flow follows, a few pixels ambiguous)."""
    scaled = np.zeros((H, W), np.float32)
    scaled[10:30, 5:25] = 2.0
    scaled[10:30, 45:65] = 2.0
    tested = np.zeros((H, W), np.int32)
    tested[10:30, 5:25] = tested[10:30, 45:65] = 3
    better = np.zeros((H, W), np.int32)
    better[10:18, 5:25] = 3  # 8 of 20 rows: 40 %
    better[10:12, 45:65] = 3  # 2 of 20 rows: 10 %
    out = drop_static_explained(scaled, tested, better, weak_fraction=0.5, max_fraction=0.25)
    assert out[10:30, 5:25].max() == 0.0
    assert np.array_equal(out[10:30, 45:65], scaled[10:30, 45:65])
    assert np.array_equal(drop_static_explained(scaled, tested, better, 0.5, 0.45), scaled)


def _moving_square(n: int = 8, side: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Frames ``[n, H, W, 3]`` uint8 of a static camera over a textured wall with a textured square moving 3 px a
    frame, and its masks ``[n, H, W]`` bool."""
    rng = np.random.default_rng(0)
    wall = cv2.GaussianBlur(rng.uniform(0, 255, (H, W)).astype(np.float32), (0, 0), 1.5)
    square = cv2.GaussianBlur(rng.uniform(0, 255, (side, side)).astype(np.float32), (0, 0), 1.5)
    rgb = np.repeat(np.repeat(wall[None, ..., None], n, 0), 3, -1)
    truth = np.zeros((n, H, W), bool)
    for i in range(n):
        x = 10 + 3 * i
        rgb[i, 20:20 + side, x:x + side] = square[..., None]
        truth[i, 20:20 + side, x:x + side] = True
    return np.clip(rgb, 0, 255).astype(np.uint8), truth


def test_densify_masks_gives_the_same_masks_with_little_flow_memory():
    """A static camera over a textured wall, a bright square moving 3 px a frame: the square is found, and with
    memory for one flow only (flows dropped and computed again) the masks are the same."""
    from dataclasses import replace

    from sc4dgs_ns.masks.dense import densify_masks

    rgb, truth = _moving_square()
    n = len(rgb)
    w2c = np.repeat(np.eye(4)[None], n, 0)
    config = MaskEstimatorConfig()
    args = (rgb, w2c, K, np.zeros(n), [np.zeros((0, 2))] * n)
    masks, stats, _ = densify_masks(*args, config)
    little, little_stats, _ = densify_masks(*args, replace(config, flow_memory_gb=1e-9))
    iou = (masks & truth).sum() / (masks | truth).sum()
    assert iou > 0.6, iou
    assert np.array_equal(masks, little)
    assert little_stats["flows_computed"] > stats["flows_computed"]


def test_a_flagged_track_keeps_a_region_too_small_to_be_kept_otherwise():
    """The square of :func:`_moving_square` under an area limit larger than itself: neither persistence nor a
    strong median keeps it, and it is lost; with a track flagged as moving on it (one sighting a frame, at its
    centre) track_seeds keeps it on every frame, and without the setting the same track does not."""
    from dataclasses import replace

    from sc4dgs_ns.masks.dense import densify_masks

    rgb, truth = _moving_square()
    n = len(rgb)
    centres = [np.argwhere(t).mean(0)[::-1][None] + 0.5 for t in truth]  # [1, 2] x, y (pixel convention)
    config = replace(MaskEstimatorConfig(), min_area_fraction=0.3)  # 1440 px, the square is 256
    args = (rgb, np.repeat(np.eye(4)[None], n, 0), K, np.zeros(n))
    seeded, _, _ = densify_masks(*args, centres, replace(config, track_seeds=True))
    unseeded, _, _ = densify_masks(*args, centres, replace(config, track_seeds=False))
    untracked, _, _ = densify_masks(*args, [np.zeros((0, 2))] * n, replace(config, track_seeds=True))
    assert not unseeded.any() and not untracked.any()
    iou = [(m & t).sum() / (m | t).sum() for m, t in zip(seeded, truth)]
    assert min(iou) > 0.5 and np.mean(iou) > 0.8, iou  # measured 0.85 / 0.92 (0.59 / 0.84 at the frames' size)


def test_quiet_pixels_fit_a_static_point_in_every_comparison_that_sees_them():
    """A pixel is quiet where every comparison that judges it finds it under the fraction: one comparison above
    it, or no static point there (inf), and it is not; one whose flow is unreliable there (0) does not count; an
    unreliable pixel, or a fraction of 0, gives none."""
    from sc4dgs_ns.masks.dense import quiet_pixels

    low, high, unjudged = np.full((2, 3), 0.1), np.full((2, 3), 0.5), np.zeros((2, 3))
    low[0, 2] = np.inf
    known = np.ones((2, 3), bool)
    known[1, 1] = False
    quiet = quiet_pixels([low, unjudged], known, 0.3)
    assert quiet.tolist() == [[True, True, False], [True, False, True]]
    assert not quiet_pixels([low, high], known, 0.3).any()
    assert not quiet_pixels([low, unjudged], known, 0.0).any()
    assert not quiet_pixels([], known, 0.3).any()


def test_densify_masks_does_not_snap_onto_a_static_strip_of_the_movers_colour():
    """The square of :func:`_moving_square` and a static strip right below its path, both tinted red, snapped within
    a wide band: GrabCut alone takes most of the strip in with the square; with snap_static_fraction the strip's
    flow, which fits the static wall in every comparison, keeps it out."""
    from dataclasses import replace

    from sc4dgs_ns.masks.dense import densify_masks

    rgb, truth = _moving_square()
    n = len(rgb)
    strip = np.zeros((H, W), bool)
    strip[36:44, 8:60] = True
    rgb = rgb.astype(np.float32)
    for i in range(n):
        red = truth[i] | strip
        rgb[i][red] = rgb[i][red] * [1.0, 0.35, 0.35] + [80, 0, 0]
    rgb = np.clip(rgb, 0, 255).astype(np.uint8)
    args = (rgb, np.repeat(np.eye(4)[None], n, 0), K, np.zeros(n), [np.zeros((0, 2))] * n)
    config = replace(MaskEstimatorConfig(), boundary_band_fraction=0.12)
    taken, _, _ = densify_masks(*args, replace(config, snap_static_fraction=0.0))
    kept_out, _, _ = densify_masks(*args, config)
    assert (taken & strip).sum() > 0.5 * n * strip.sum()
    near = np.stack([cv2.dilate(t.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(bool) for t in truth])
    assert not (kept_out & strip & ~near).any()  # GrabCut may take the strip's pixels within 2 px of the mask
    assert (kept_out & truth).sum() / (kept_out | truth).sum() > 0.95


def test_a_second_pass_takes_the_frames_with_nothing_to_leave_out_from_the_first():
    """The square of :func:`_moving_square` replaced by the static wall from frame 5 on (and no hold to carry it
    there): the first pass marks nothing on some frame, so the second pass would refit its pairs exactly as the
    first did; it takes that frame's residuals from the first pass instead, and counts it. (A static camera: the
    refits change nothing, so a pass that reused too many frames would still give the same masks; the count is
    what tells.)"""
    from dataclasses import replace

    from sc4dgs_ns.masks.dense import densify_masks

    rgb, _ = _moving_square()
    rgb[5:] = rgb[0].copy()
    rgb[5:, 20:36, 10:26] = rgb[7, 0:16, 0:16]  # a patch of the wall over the square's place in frame 0
    n = len(rgb)
    args = (rgb, np.repeat(np.eye(4)[None], n, 0), K, np.zeros(n), [np.zeros((0, 2))] * n)
    config = replace(MaskEstimatorConfig(), hold_frames=0)
    first, first_stats, _ = densify_masks(*args, replace(config, refit_exclusion_passes=0))
    empty = int((~first.any(axis=(1, 2))).sum())
    second, second_stats, _ = densify_masks(*args, replace(config, refit_exclusion_passes=1))
    assert 0 < empty < n and first_stats["reused_frames"] == 0
    assert second_stats["dense_passes"] == 2 and second_stats["reused_frames"] == empty
    assert np.array_equal(first, second)
    for key in ("occluded_fraction_mean", "flow_threshold_px_median"):
        assert second_stats[key] == first_stats[key]


@pytest.mark.parametrize("frames", [1, 10])
def test_densify_masks_reports_every_frame_of_every_pass(frames):
    """The progress callback runs once per frame and pass (:func:`refit_passes` + 1), so a bar sized by it
    completes: with a single frame (nothing to compare) and where the second pass is skipped (a static video:
    nothing to leave out), as on a video with a mover."""
    from dataclasses import replace

    from sc4dgs_ns.masks.dense import densify_masks, refit_passes

    rgb, _ = _moving_square()
    rgb = rgb[:frames]
    if frames > 1:
        rgb[:] = rgb[0]
    n = len(rgb)
    config = replace(MaskEstimatorConfig(), refit_exclusion_passes=1)
    calls = []
    masks, _, _ = densify_masks(rgb, np.repeat(np.eye(4)[None], n, 0), K, np.zeros(n), [np.zeros((0, 2))] * n,
                                config, progress=lambda: calls.append(1))
    assert not masks.any()
    assert len(calls) == n * (refit_passes(config) + 1) == 2 * n


def test_the_calibration_masks_are_the_same_masks_snapped_within_their_own_band():
    """The masks for the calibration come from the same residuals and regions, only snapped (and held) within
    calibration_band_fraction: with the band of the written masks they are those masks, with another band the
    masks the written ones would be at that band (a static camera: the second pass's refits change nothing). The
    written masks alone keep GrabCut out of the quiet pixels (snap_static_fraction, off here but for the last
    check): the calibration's masks are the same with it or without."""
    from dataclasses import replace

    from sc4dgs_ns.masks.dense import densify_masks

    rgb, truth = _moving_square()
    n = len(rgb)
    args = (rgb, np.repeat(np.eye(4)[None], n, 0), K, np.zeros(n), [np.zeros((0, 2))] * n)
    config = replace(MaskEstimatorConfig(), snap_static_fraction=0.0)
    masks, _, same = densify_masks(*args, replace(config, calibration_band_fraction=config.boundary_band_fraction))
    assert same is masks and masks.any()
    wide, _, unsnapped = densify_masks(*args, replace(config, calibration_band_fraction=0.0))
    assert np.array_equal(wide, masks) and not np.array_equal(unsnapped, wide)
    assert np.array_equal(unsnapped, densify_masks(*args, replace(config, boundary_band_fraction=0.0))[0])
    video = planes_video(mover_step=0.1, mover_size_m=1.8, seed=0)  # two passes that differ: the last one's finish
    n = len(video["rgb"])
    args = (video["rgb"], video["w2c"], video["K"], np.full(n, 1.5 / video["near_depth"]), [np.zeros((0, 2))] * n)
    masks, _, again = densify_masks(*args, replace(config, calibration_band_fraction=config.boundary_band_fraction
                                                   + 1e-12))
    assert again is not masks and np.array_equal(again, masks)
    written, _, calibration = densify_masks(*args, MaskEstimatorConfig())
    assert np.array_equal(calibration, densify_masks(*args, config)[2])
    assert written.sum() < masks.sum()  # the quiet pixels kept out of the written ones


def test_densify_masks_matches_brightness_between_frames():
    """The moving square under a lighting change (frames 0.8-1.2 x as bright), with the flow at the frames' own
    80 px: found with the brightness matched (IoU 0.84 measured with the full-resolution flow, 0.69 with the
    half-resolution one), worse without it (0.66; 0.0 with the half-resolution flow, whose errors on the wall swamp
    it). On the frames enlarged as by default the flow is better either way (0.92 matched, 0.87 not)."""
    from dataclasses import replace

    from sc4dgs_ns.masks.dense import densify_masks

    rgb, truth = _moving_square()
    light = np.array([1.0, 1.0, 0.8, 0.8, 1.2, 1.2, 0.85, 0.85])
    rgb = np.clip(rgb * light[:, None, None, None], 0, 255).astype(np.uint8)
    n = len(rgb)
    args = (rgb, np.repeat(np.eye(4)[None], n, 0), K, np.zeros(n), [np.zeros((0, 2))] * n)

    def iou(masks: np.ndarray) -> float:
        return (masks & truth).sum() / max((masks | truth).sum(), 1)

    native = replace(MaskEstimatorConfig(), flow_min_long_side_px=0)
    masks, stats, _ = densify_masks(*args, native)
    unmatched, unmatched_stats, _ = densify_masks(*args, replace(native, gain_tolerance=0.0))
    assert stats["gain_matched_pairs"] > 0 and unmatched_stats["gain_matched_pairs"] == 0
    assert iou(masks) > 0.75 and iou(unmatched) < iou(masks) - 0.1
    assert iou(densify_masks(*args, MaskEstimatorConfig())[0]) > 0.85
    coarse = replace(native, flow_finest_scale=1)
    assert iou(densify_masks(*args, coarse)[0]) > 0.5
    assert iou(densify_masks(*args, replace(coarse, gain_tolerance=0.0))[0]) < 0.3


def test_brightness_gain_ignores_saturated_and_implausible_ratios():
    """Half the pixels blown out in both frames (their ratio stays 1): the gain is still the change of the rest;
    a ratio beyond 2x is no lighting change the flow could have matched: 1."""
    rng = np.random.default_rng(0)
    grey_j = rng.uniform(40, 180, (H, W))
    grey_j[:, : W // 2] = 255
    grey_i = np.clip(grey_j * 1.25, 0, 255).astype(np.uint8)
    flow, reliable = np.zeros((H, W, 2), np.float32), np.ones((H, W), bool)
    assert brightness_gain(grey_i, grey_j.astype(np.uint8), flow, reliable) == pytest.approx(1.25, rel=0.02)
    dark = np.clip(grey_j * 0.3, 0, 255).astype(np.uint8)
    assert brightness_gain(np.clip(dark * 3.0, 0, 255).astype(np.uint8), dark, flow, reliable) == 1.0
