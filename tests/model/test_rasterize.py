"""Tests for sc4dgs_ns.model.rasterize: the torch reference against closed forms, gsplat's rules and gsplat's
densification strategy (CPU)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sc4dgs_ns.model import rasterize as rast
from sc4dgs_ns.model.rasterize import rasterize_gaussians

EPS2D = 0.3


def _camera(width: int, height: int, focal_px: float, dtype=torch.float32):
    viewmats = torch.eye(4, dtype=dtype)[None]
    Ks = torch.tensor([[focal_px, 0.0, width / 2], [0.0, focal_px, height / 2], [0.0, 0.0, 1.0]], dtype=dtype)[None]
    return viewmats, Ks


def _identity_quats(n: int, dtype=torch.float32) -> torch.Tensor:
    return torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=dtype).repeat(n, 1)


def _random_scene(n: int, seed: int, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g, dtype=dtype) * torch.tensor([0.6, 0.4, 0.3], dtype=dtype)
    means[:, 2] += 3.0
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = torch.rand(n, 3, generator=g, dtype=dtype) * 0.08 + 0.02
    opacities = torch.rand(n, generator=g, dtype=dtype) * 0.9 + 0.05
    colors = torch.rand(n, 3, generator=g, dtype=dtype)
    return means, quats, scales, opacities, colors


def _naive_render(means, quats, scales, opacities, colors, viewmats, Ks, width, height, background=None):
    """Pixel-by-pixel loop over gsplat's rules (projection from the module, compositing written out again)."""
    radii, means2d, depths, conics, _ = rast._project(means, quats, scales, viewmats, Ks, width, height, EPS2D,
                                                      0.01, 1e10, 0.0, False)
    radii, means2d, depths, conics = radii[0].numpy(), means2d[0].detach().numpy(), depths[0].numpy(), conics[0].numpy()
    ts = rast.TILE_SIZE
    order = [g for g in np.argsort(depths, kind="stable") if radii[g] > 0]
    image = np.zeros((height, width, colors.shape[1]))
    alpha_img = np.zeros((height, width))
    for i in range(height):
        for j in range(width):
            px, py = j + 0.5, i + 0.5
            trans, out = 1.0, np.zeros(colors.shape[1])
            for g in order:
                lo = np.floor((means2d[g] - radii[g]) / ts).clip(min=0)
                hi = np.ceil((means2d[g] + radii[g]) / ts)
                if not (lo[0] <= j // ts < hi[0] and lo[1] <= i // ts < hi[1]):
                    continue
                dx, dy = means2d[g, 0] - px, means2d[g, 1] - py
                a, b, c = conics[g]
                sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
                alpha = min(0.999, float(opacities[g]) * math.exp(-sigma))
                if sigma < 0 or alpha < 1 / 255:
                    continue
                if trans * (1 - alpha) <= 1e-4:
                    break
                out += colors[g].numpy() * alpha * trans
                trans *= 1 - alpha
            image[i, j] = out + (0 if background is None else trans * background.numpy())
            alpha_img[i, j] = 1 - trans
    return image, alpha_img


def test_projection_matches_gsplat_torch_reference():
    from gsplat.cuda._torch_impl import _fully_fused_projection, _quat_scale_to_covar_preci

    width, height = 48, 32
    means, quats, scales, _, _ = _random_scene(200, seed=1)
    means[:5, 2] = -1.0  # behind the camera
    viewmats, Ks = _camera(width, height, 40.0)
    viewmats = torch.cat([viewmats, torch.tensor([[[0.96, 0.0, 0.28, 0.1], [0.0, 1.0, 0.0, 0.0],
                                                   [-0.28, 0.0, 0.96, 0.3], [0.0, 0.0, 0.0, 1.0]]])])
    Ks = Ks.repeat(2, 1, 1)
    ours = rast._project(means, quats, scales, viewmats, Ks, width, height, EPS2D, 0.01, 1e10, 0.0, True)
    covars, _ = _quat_scale_to_covar_preci(quats, scales, compute_preci=False)
    theirs = _fully_fused_projection(means, covars, viewmats, Ks, width, height, EPS2D, calc_compensations=True)
    assert torch.equal(ours[0], theirs[0]) and ours[0].dtype == torch.int32 and ours[0].shape == (2, 200)
    assert torch.all(ours[0][:, :5] == 0) and torch.all(ours[0] >= 0) and (ours[0] > 0).sum() > 100
    visible = ours[0] > 0
    for mine, ref in zip(ours[1:], theirs[1:]):
        torch.testing.assert_close(mine[visible], ref[visible], rtol=1e-5, atol=1e-5)


def test_single_isotropic_gaussian_matches_closed_form():
    width, height, focal, depth, scale, opacity = 64, 48, 50.0, 2.0, 0.1, 0.9
    viewmats, Ks = _camera(width, height, focal)
    means = torch.tensor([[0.0, 0.0, depth]])
    colour = torch.tensor([[0.2, 0.5, 1.0]])
    img, alpha, meta = rasterize_gaussians(means, _identity_quats(1), torch.full((1, 3), scale),
                                           torch.tensor([opacity]), colour, viewmats, Ks, width, height)
    var = (focal * scale / depth) ** 2 + EPS2D  # projected variance + blur, pixels^2
    radius = math.ceil(3 * math.sqrt(var))
    assert meta["radii"][0, 0].item() == radius
    v, u = np.meshgrid(np.arange(height) + 0.5, np.arange(width) + 0.5, indexing="ij")
    expected = opacity * np.exp(-0.5 * ((u - width / 2) ** 2 + (v - height / 2) ** 2) / var)
    expected[expected < 1 / 255] = 0
    tile_lo = np.floor((np.array([width, height]) / 2 - radius) / 16)
    tile_hi = np.ceil((np.array([width, height]) / 2 + radius) / 16)
    in_tiles = ((u // 16 >= tile_lo[0]) & (u // 16 < tile_hi[0]) & (v // 16 >= tile_lo[1]) & (v // 16 < tile_hi[1]))
    expected[~in_tiles] = 0
    np.testing.assert_allclose(alpha[0, ..., 0].numpy(), expected, atol=1e-4)
    np.testing.assert_allclose(img[0].numpy(), expected[..., None] * colour.numpy(), atol=1e-4)
    assert img.shape == (1, height, width, 3) and alpha.shape == (1, height, width, 1)


def test_pixel_centres_are_at_half_integers():
    width, height = 24, 16
    viewmats, Ks = _camera(width, height, 40.0)
    Ks[0, 0, 2], Ks[0, 1, 2] = 10.5, 7.5  # the mean lands on the centre of pixel [row 7, col 10]
    img, _, meta = rasterize_gaussians(torch.tensor([[0.0, 0.0, 2.0]]), _identity_quats(1), torch.full((1, 3), 0.05),
                                       torch.tensor([0.8]), torch.ones(1, 1), viewmats, Ks, width, height)
    np.testing.assert_allclose(meta["means2d"][0, 0].detach().numpy(), [10.5, 7.5], atol=1e-6)
    image = img[0, ..., 0]
    assert tuple(np.unravel_index(image.argmax().item(), image.shape)) == (7, 10)
    assert image[7, 10].item() == pytest.approx(0.8, abs=1e-6)
    assert image[7, 9].item() == pytest.approx(image[7, 11].item(), abs=1e-6)
    assert image[6, 10].item() == pytest.approx(image[8, 10].item(), abs=1e-6)


def test_matches_pixel_by_pixel_reference_with_background():
    width, height = 40, 20
    scene = _random_scene(24, seed=3)
    viewmats, Ks = _camera(width, height, 30.0)
    background = torch.tensor([0.1, 0.7, 0.3])
    img, alpha, _ = rasterize_gaussians(*scene, viewmats, Ks, width, height, backgrounds=background[None])
    expected, expected_alpha = _naive_render(*scene, viewmats, Ks, width, height, background)
    np.testing.assert_allclose(img[0].numpy(), expected, atol=1e-5)
    np.testing.assert_allclose(alpha[0, ..., 0].numpy(), expected_alpha, atol=1e-5)


def test_opaque_stack_stops_before_transmittance_limit():
    width, height = 16, 16
    viewmats, Ks = _camera(width, height, 20.0)
    Ks[0, :2, 2] = 8.5  # the means land on the centre of pixel [8, 8]
    n = 6
    means = torch.stack([torch.zeros(n), torch.zeros(n), torch.linspace(2.0, 3.0, n)], -1)
    colors = torch.eye(n)  # one channel per Gaussian shows who contributed
    img, alpha, _ = rasterize_gaussians(means, _identity_quats(n), torch.full((n, 3), 0.5), torch.full((n,), 0.95),
                                        colors, viewmats, Ks, width, height)
    centre = img[0, 8, 8]
    # T after k Gaussians is 0.05^k: 1.25e-4 after the 3rd; the 4th would bring it below 1e-4, so it and all
    # behind it are left out
    np.testing.assert_allclose(centre[:3].numpy(), [0.95, 0.95 * 0.05, 0.95 * 0.05 ** 2], rtol=1e-5)
    assert torch.all(centre[3:] == 0)
    assert alpha[0, 8, 8, 0].item() == pytest.approx(1 - 0.05 ** 3, abs=1e-6)


def test_two_gaussians_composite_in_depth_order_whatever_the_input_order():
    width, height = 32, 24
    viewmats, Ks = _camera(width, height, 30.0)
    means = torch.tensor([[0.0, 0.0, 4.0], [0.05, 0.0, 2.0]])  # the second one is nearer
    scales = torch.tensor([[0.3, 0.3, 0.3], [0.15, 0.15, 0.15]])
    opacities = torch.tensor([0.9, 0.8])
    colors = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    args = (viewmats, Ks, width, height)
    img, _, _ = rasterize_gaussians(means, _identity_quats(2), scales, opacities, colors, *args)
    flip = [1, 0]
    img_swapped, _, _ = rasterize_gaussians(means[flip], _identity_quats(2), scales[flip], opacities[flip],
                                            colors[flip], *args)
    torch.testing.assert_close(img, img_swapped, atol=0, rtol=0)
    centre = img[0, 12, 16]
    assert centre[2] > 0.75 and centre[2] > 3 * centre[0]  # the nearer blue one dominates
    assert centre[0] > 0  # the red one shows through


def test_background_fills_empty_pixels_and_depth_modes():
    width, height = 32, 16
    viewmats, Ks = _camera(width, height, 30.0)
    means = torch.tensor([[0.0, 0.0, 2.5]])
    bg = torch.tensor([[0.25, 0.5, 0.75]])
    args = (means, _identity_quats(1), torch.full((1, 3), 0.1), torch.tensor([0.7]), torch.ones(1, 3), viewmats, Ks,
            width, height)
    img, alpha, _ = rasterize_gaussians(*args, backgrounds=bg)
    np.testing.assert_allclose(img[0].numpy(), (alpha[0] + (1 - alpha[0]) * bg[0]).numpy(), atol=1e-6)
    np.testing.assert_allclose(img[0, 0, 0].numpy(), bg[0].numpy(), atol=1e-6)  # far corner: no Gaussian there
    rgbd, alpha_d, _ = rasterize_gaussians(*args, backgrounds=bg, render_mode="RGB+D")
    acc_depth, _, _ = rasterize_gaussians(*args, render_mode="D")
    exp_depth, _, _ = rasterize_gaussians(*args, render_mode="ED")
    rgbed, _, _ = rasterize_gaussians(*args, render_mode="RGB+ED")
    assert rgbd.shape[-1] == 4 and acc_depth.shape[-1] == 1 and rgbed.shape[-1] == 4
    torch.testing.assert_close(rgbd[..., :3], img)
    torch.testing.assert_close(rgbd[..., 3:], acc_depth)  # the depth channel gets no background
    torch.testing.assert_close(acc_depth, 2.5 * alpha_d)
    seen = alpha_d[..., 0] > 0
    np.testing.assert_allclose(exp_depth[..., 0][seen].numpy(), 2.5, rtol=1e-5)
    torch.testing.assert_close(rgbed[..., 3:], exp_depth)


def test_near_far_and_radius_clip_culling():
    width, height = 32, 16
    viewmats, Ks = _camera(width, height, 30.0)
    means = torch.tensor([[0.0, 0.0, 0.005], [0.0, 0.0, 50.0], [0.0, 0.0, 2.0], [0.0, 0.0, -2.0]])
    n = len(means)
    _, alpha, meta = rasterize_gaussians(means, _identity_quats(n), torch.full((n, 3), 0.1), torch.full((n,), 0.9),
                                         torch.ones(n, 3), viewmats, Ks, width, height, far_plane=10.0)
    assert meta["radii"].dtype == torch.int32 and meta["radii"].shape == (1, n)
    assert meta["radii"][0].tolist()[0:2] == [0, 0] and meta["radii"][0, 2] > 0 and meta["radii"][0, 3] == 0
    clipped = rasterize_gaussians(means, _identity_quats(n), torch.full((n, 3), 0.1), torch.full((n,), 0.9),
                                  torch.ones(n, 3), viewmats, Ks, width, height, far_plane=10.0,
                                  radius_clip=float(meta["radii"][0, 2]))
    assert torch.all(clipped[2]["radii"] == 0) and torch.all(clipped[1] == 0)
    assert alpha.max() > 0.8


def test_antialiased_mode_compensates_opacity():
    width, height, focal, depth, scale, opacity = 32, 32, 40.0, 2.0, 0.05, 0.9
    viewmats, Ks = _camera(width, height, focal)
    args = (torch.tensor([[0.0, 0.0, depth]]), _identity_quats(1), torch.full((1, 3), scale), torch.tensor([opacity]),
            torch.ones(1, 1), viewmats, Ks, width, height)
    _, alpha, meta = rasterize_gaussians(*args, rasterize_mode="antialiased")
    var = (focal * scale / depth) ** 2
    assert meta["opacities"][0, 0].item() == pytest.approx(opacity * var / (var + EPS2D), rel=1e-5)
    assert alpha[0, 15, 15, 0].item() == pytest.approx(
        opacity * var / (var + EPS2D) * math.exp(-0.25 / (var + EPS2D)), rel=1e-5)


def test_chunked_compositing_matches_one_chunk(monkeypatch):
    width, height = 32, 32
    scene = [t.requires_grad_(True) for t in _random_scene(60, seed=5)]
    viewmats, Ks = _camera(width, height, 30.0)

    def render_and_grads():
        img, alpha, meta = rasterize_gaussians(*scene, viewmats, Ks, width, height, absgrad=True)
        meta["means2d"].retain_grad()
        ((img * torch.linspace(0, 1, 3)).sum() + alpha.square().sum()).backward()
        out = [img.detach(), alpha.detach(), meta["means2d"].grad, meta["means2d"].absgrad.clone()]
        out += [t.grad.clone() for t in scene]
        for t in scene:
            t.grad = None
        return out

    whole = render_and_grads()
    monkeypatch.setattr(rast, "PAIRS_PER_CHUNK", rast.TILE_SIZE ** 2 * 3)  # 3 Gaussians per tile per chunk
    chunked = render_and_grads()
    for a, b in zip(whole, chunked):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


def test_gradcheck_wrt_all_gaussian_parameters():
    width, height = 8, 6
    dtype = torch.float64
    viewmats, Ks = _camera(width, height, 10.0, dtype)
    means = torch.tensor([[0.0, 0.0, 2.0], [0.2, -0.1, 2.5], [-0.3, 0.15, 3.0]], dtype=dtype)
    quats = torch.tensor([[1.0, 0.1, 0.0, 0.2], [0.9, -0.2, 0.3, 0.0], [0.7, 0.0, 0.5, 0.1]], dtype=dtype)
    scales = torch.tensor([[0.8, 0.6, 0.5], [0.7, 0.9, 0.4], [1.0, 0.8, 0.6]], dtype=dtype)
    opacities = torch.tensor([0.5, 0.6, 0.4], dtype=dtype)
    colors = torch.tensor([[0.9, 0.1, 0.3], [0.2, 0.8, 0.4], [0.3, 0.3, 0.9]], dtype=dtype)
    inputs = [t.requires_grad_(True) for t in (means, quats, scales, opacities, colors)]
    background = torch.tensor([[0.1, 0.2, 0.3]], dtype=dtype)

    def render(*params):
        img, alpha, _ = rasterize_gaussians(*params, viewmats, Ks, width, height, backgrounds=background,
                                            render_mode="RGB+D")
        return img, alpha

    assert torch.autograd.gradcheck(render, inputs, eps=1e-6, atol=1e-5)


def test_spherical_harmonics_follow_gsplat_convention():
    width, height = 16, 16
    sh_c0, sh_c1 = 0.28209479177387814, 0.4886025119029199
    mean = torch.tensor([[0.0, 0.0, 0.0]])
    coeffs = torch.zeros(1, 9, 3)
    coeffs[0, 0] = torch.tensor([0.5, 0.2, -0.1])
    coeffs[0, 1:4] = torch.tensor([[0.3, 0.0, 0.0], [0.0, 0.4, 0.0], [0.0, 0.0, -0.5]])
    coeffs[0, 4:] = 5.0  # degree-2 bands: ignored for sh_degree=1
    _, Ks = _camera(width, height, 20.0)
    for cam_centre in ([0.0, 0.0, -3.0], [3.0, 0.0, 0.0], [0.0, -3.0, 0.0]):
        centre = torch.tensor(cam_centre)
        forward = -centre / centre.norm()  # the camera looks at the origin
        up = torch.tensor([0.0, 0.0, 1.0]) if abs(forward[2]) < 0.9 else torch.tensor([0.0, 1.0, 0.0])
        right = torch.linalg.cross(forward, up)
        down = torch.linalg.cross(forward, right)
        rot = torch.stack([right / right.norm(), down / down.norm(), forward])  # rows: camera axes in world
        w2c = torch.eye(4)
        w2c[:3, :3], w2c[:3, 3] = rot, -rot @ centre
        img, alpha, _ = rasterize_gaussians(mean, _identity_quats(1), torch.full((1, 3), 0.2), torch.tensor([0.99]),
                                            coeffs, w2c[None], Ks, width, height, sh_degree=1)
        x, y, z = (mean[0] - centre) / (mean[0] - centre).norm()  # view direction, camera -> Gaussian
        rgb = sh_c0 * coeffs[0, 0] - sh_c1 * y * coeffs[0, 1] + sh_c1 * z * coeffs[0, 2] - sh_c1 * x * coeffs[0, 3]
        expected = torch.clamp_min(rgb + 0.5, 0.0)
        torch.testing.assert_close(img[0, 8, 8] / alpha[0, 8, 8, 0], expected, atol=1e-5, rtol=1e-5)


def test_degree_two_sh_bases_match_gsplat_cuda_kernel():
    # the degree-2 bases as written in gsplat/cuda/csrc/spherical_harmonics.cuh (sh_coeffs_to_color_fast)
    g = torch.Generator().manual_seed(2)
    means = torch.randn(6, 3, generator=g, dtype=torch.float64)
    coeffs = torch.randn(6, 9, 3, generator=g, dtype=torch.float64)
    viewmats = torch.eye(4, dtype=torch.float64)[None]
    viewmats[0, :3, 3] = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)  # camera centre at -t
    colours = rast._sh_colors(2, means, coeffs, viewmats, torch.ones(1, 6, dtype=torch.int32))[0]
    dirs = means + viewmats[0, :3, 3]  # Gaussian - camera centre
    x, y, z = (dirs / dirs.norm(dim=-1, keepdim=True)).unbind(-1)
    bases = torch.stack([
        torch.full_like(x, 0.2820947917738781), -0.48860251190292 * y, 0.48860251190292 * z, -0.48860251190292 * x,
        0.5462742152960395 * 2 * x * y, -1.092548430592079 * z * y, 0.9461746957575601 * z * z - 0.3153915652525201,
        -1.092548430592079 * z * x, 0.5462742152960395 * (x * x - y * y)], -1)  # [6, 9]
    expected = torch.clamp_min((bases[..., None] * coeffs).sum(1) + 0.5, 0.0)
    torch.testing.assert_close(colours, expected)


def test_absgrad_is_sum_of_per_pixel_absolute_gradients():
    width, height = 16, 16
    viewmats, Ks = _camera(width, height, 20.0)
    means = torch.tensor([[0.0, 0.0, 2.0]], requires_grad=True)
    args = (_identity_quats(1), torch.full((1, 3), 0.2), torch.tensor([0.8]), torch.ones(1, 1), viewmats, Ks,
            width, height)
    img, _, meta = rasterize_gaussians(means, *args, absgrad=True)
    meta["means2d"].retain_grad()
    img[0, :, :, 0].sum().backward()  # symmetric image: the gradients of the halves cancel, their sizes do not
    grad, absgrad = meta["means2d"].grad[0, 0], meta["means2d"].absgrad[0, 0]
    assert torch.all(grad.abs() < 1e-5) and torch.all(absgrad > 0.1)
    img, _, meta = rasterize_gaussians(means, *args, absgrad=True)
    meta["means2d"].retain_grad()
    img[0, 5, 6, 0].backward()  # one pixel: |sum| = sum |.|
    torch.testing.assert_close(meta["means2d"].absgrad, meta["means2d"].grad.abs())


@pytest.mark.parametrize("absgrad", [False, True])
def test_default_strategy_densifies_and_prunes_on_cpu(absgrad: bool, monkeypatch):
    import gsplat.strategy.default as default_strategy
    from gsplat.strategy import DefaultStrategy

    changed = {}
    for op in ("duplicate", "split", "remove"):  # count the Gaussians each densification op receives
        def counted(*args, _op=op, _fn=getattr(default_strategy, op), **kwargs):
            changed[_op] = changed.get(_op, 0) + int(kwargs["mask"].sum())
            return _fn(*args, **kwargs)

        monkeypatch.setattr(default_strategy, op, counted)

    width, height, n = 32, 24, 40
    means, quats, scales, opacities, colors = _random_scene(n, seed=11)
    log_scales = torch.log(scales)
    log_scales[: n // 2] = math.log(0.005)  # small: duplicated
    logit_opacities = torch.logit(opacities)
    logit_opacities[-4:] = -8.0  # sigmoid < prune_opa: pruned
    params = torch.nn.ParameterDict({
        "means": means, "quats": quats, "scales": log_scales, "opacities": logit_opacities, "colors": colors})
    optimizers = {k: torch.optim.Adam([p], lr=1e-3) for k, p in params.items()}
    strategy = DefaultStrategy(refine_start_iter=1, refine_every=3, reset_every=1000, grow_grad2d=1e-9,
                               grow_scale3d=0.01, prune_opa=0.005, absgrad=absgrad)
    strategy.check_sanity(params, optimizers)
    state = strategy.initialize_state(scene_scale=1.0)
    viewmats, Ks = _camera(width, height, 30.0)
    target = torch.rand(1, height, width, 3, generator=torch.Generator().manual_seed(0))
    sizes = []
    for step in range(5):
        img, _, info = rasterize_gaussians(params["means"], params["quats"], torch.exp(params["scales"]),
                                           torch.sigmoid(params["opacities"]), params["colors"], viewmats, Ks,
                                           width, height, absgrad=absgrad)
        strategy.step_pre_backward(params, optimizers, state, step, info)
        (img - target).abs().mean().backward()
        strategy.step_post_backward(params, optimizers, state, step, info, packed=False)
        for opt in optimizers.values():
            opt.step()
            opt.zero_grad(set_to_none=True)
        sizes.append(len(params["means"]))
    visible = int((info["radii"] > 0).sum())
    assert sizes[:3] == [n] * 3  # refinement happens at step 3 only
    assert changed["duplicate"] > 0 and changed["split"] > 0 and changed["remove"] >= 4
    assert sizes[3] == n + changed["duplicate"] + changed["split"] - changed["remove"] and sizes[4] == sizes[3]
    assert state["grad2d"].shape == (sizes[3],) and visible > 0
    assert torch.all(torch.sigmoid(params["opacities"]) > 0.005)  # the transparent ones are gone
    assert all(p.shape[0] == sizes[3] for p in params.values())


def test_bad_inputs_raise_value_error():
    viewmats, Ks = _camera(8, 8, 10.0)
    scene = _random_scene(3, seed=0)
    with pytest.raises(ValueError, match="scales"):
        rasterize_gaussians(scene[0], scene[1], scene[2][:2], *scene[3:], viewmats, Ks, 8, 8)
    with pytest.raises(ValueError, match="render_mode"):
        rasterize_gaussians(*scene, viewmats, Ks, 8, 8, render_mode="RGBD")
    with pytest.raises(ValueError, match="gsplat"):
        rasterize_gaussians(*scene, viewmats, Ks, 8, 8, backend="gsplat")
    with pytest.raises(ValueError, match="packed"):
        rasterize_gaussians(*scene, viewmats, Ks, 8, 8, packed=True)


def test_camera_batch_equals_single_cameras_and_empty_scene():
    width, height = 24, 16
    scene = _random_scene(30, seed=7)
    viewmats, Ks = _camera(width, height, 20.0)
    moved = viewmats.clone()
    moved[0, 0, 3] = 0.2
    both_v, both_k = torch.cat([viewmats, moved]), Ks.repeat(2, 1, 1)
    per_camera_colors = torch.stack([scene[4], 1 - scene[4]])  # [C, N, 3]
    img, alpha, meta = rasterize_gaussians(*scene[:4], per_camera_colors, both_v, both_k, width, height)
    assert meta["n_cameras"] == 2 and meta["means2d"].shape == (2, 30, 2) and img.shape == (2, height, width, 3)
    for c, (v, colours) in enumerate([(viewmats, scene[4]), (moved, 1 - scene[4])]):
        single, single_alpha, _ = rasterize_gaussians(*scene[:4], colours, v, Ks, width, height)
        torch.testing.assert_close(img[c], single[0])
        torch.testing.assert_close(alpha[c], single_alpha[0])
    empty = [t[:0] for t in scene]
    img, alpha, meta = rasterize_gaussians(*empty, viewmats, Ks, width, height, backgrounds=torch.ones(1, 3))
    assert torch.all(img == 1) and torch.all(alpha == 0) and meta["radii"].shape == (1, 0)


def _relative_error(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm().clamp_min(1e-12))


@pytest.mark.cuda
@pytest.mark.parametrize("num_gaussians", [1000, 20000])
def test_gsplat_matches_the_torch_reference_on_cuda(num_gaussians):
    """gsplat's CUDA kernels and the torch reference agree on images and on every parameter's gradient (480x270;
    measured on an H200: image mean abs. difference 3e-7, gradient relative error <= 2.5e-5)."""
    width, height = 480, 270
    scene = [x.cuda() for x in _random_scene(num_gaussians, seed=num_gaussians)]
    viewmats, Ks = (x.cuda() for x in _camera(width, height, 400.0))
    weights = torch.rand(height, width, 4, generator=torch.Generator().manual_seed(1)).cuda()
    results = {}
    for backend in ("gsplat", "torch"):
        params = [x.clone().requires_grad_(True) for x in scene]
        image, alpha, _ = rasterize_gaussians(*params, viewmats, Ks, width, height, backend=backend)
        (torch.cat([image[0], alpha[0]], -1) * weights).sum().backward()
        results[backend] = (image.detach(), alpha.detach(), [p.grad for p in params])
    (img_gs, alpha_gs, grads_gs), (img_ref, alpha_ref, grads_ref) = results["gsplat"], results["torch"]
    assert (img_gs - img_ref).abs().mean() < 1e-5
    assert (alpha_gs - alpha_ref).abs().mean() < 1e-5
    for name, g_gs, g_ref in zip(("means", "quats", "scales", "opacities", "colors"), grads_gs, grads_ref):
        assert _relative_error(g_gs, g_ref) < 2e-4, name
