"""Gaussian splatting rasterizer with gsplat 1.4.0's ``gsplat.rasterization`` semantics on every device.

:func:`rasterize_gaussians` calls gsplat's CUDA kernels for CUDA tensors and an exact pure-torch reference otherwise
(CPU tests and machines without a GPU). The reference follows gsplat's kernels rule by rule:

* **Projection** (``fully_fused_projection``): Gaussians with camera depth ``z < near_plane`` or ``z > far_plane`` are
  culled; the 2D covariance is ``J W Sigma W^T J^T`` with the Jacobian's ``x/z, y/z`` clamped to 1.3x the field of
  view; ``eps2d`` is added to its diagonal (the blur); the radius is ``ceil(3 sqrt(lambda_max))`` pixels; Gaussians
  with ``radius <= radius_clip`` or whose ``[mean - radius, mean + radius]`` box misses the image get ``radii = 0``.
  ``"antialiased"`` multiplies opacities by ``sqrt(det(Sigma2d) / det(Sigma2d + eps2d I))``.
* **Tiles** (``isect_tiles``): a Gaussian is evaluated only at pixels of the 16x16 tiles its radius box touches,
  nearest first (stable sort on camera depth).
* **Compositing** (``rasterize_to_pixels``): at pixel ``[row i, col j]`` the Gaussian is evaluated at the pixel
  centre ``(j + 0.5, i + 0.5)`` (the project's convention, :mod:`sc4dgs_ns.geometry`);
  ``alpha = min(0.999, opacity * exp(-sigma))``, Gaussians with ``alpha < 1/255`` (or ``sigma < 0``) are skipped,
  and a pixel stops *before* the Gaussian that would bring its transmittance to ``<= 1e-4``. ``render_alphas`` is
  ``1 - T``; backgrounds are added as ``T * background``.

The reference composites a bounded number of (pixel, Gaussian) pairs at a time and recomputes each chunk in the
backward pass (activation checkpointing), so memory stays at a few hundred MB whatever the scene size.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import torch
from torch import Tensor

from sc4dgs_ns.geometry import OPENCV_TO_PIXEL_CENTRE

RenderMode = Literal["RGB", "D", "ED", "RGB+D", "RGB+ED"]

TILE_SIZE = 16
"""Tile edge in pixels (gsplat's default ``tile_size``)."""

ALPHA_MAX = 0.999
"""Largest alpha a single Gaussian may reach."""

ALPHA_MIN = 1.0 / 255.0
"""Gaussians with a smaller alpha at a pixel are skipped there."""

TRANSMITTANCE_MIN = 1e-4
"""A pixel stops before the Gaussian that would bring its transmittance to this or lower."""

PAIRS_PER_CHUNK = 1 << 21
"""(pixel, Gaussian) pairs the torch reference composites at once; bounds its memory (~100 B per pair)."""


def rasterize_gaussians(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    colors: Tensor,  # [(C,) N, D] or [(C,) N, K, 3]
    viewmats: Tensor,  # [C, 4, 4]
    Ks: Tensor,  # [C, 3, 3]
    width: int,
    height: int,
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    sh_degree: int | None = None,
    backgrounds: Tensor | None = None,  # [C, D]
    render_mode: RenderMode = "RGB",
    packed: bool = False,
    absgrad: bool = False,
    rasterize_mode: Literal["classic", "antialiased"] = "classic",
    eps2d: float = 0.3,
    radius_clip: float = 0.0,
    backend: Literal["auto", "gsplat", "torch"] = "auto",
) -> tuple[Tensor, Tensor, dict[str, Any]]:
    """Render Gaussians into C cameras exactly as ``gsplat.rasterization`` (gsplat 1.4.0) does.

    Args:
        means: Gaussian centres in world coordinates. [N, 3]
        quats: rotations as quaternions (w, x, y, z), not necessarily unit. [N, 4]
        scales: standard deviations along the rotated axes (linear, not log). [N, 3]
        opacities: opacities in [0, 1] (after the sigmoid). [N]
        colors: per-Gaussian features [N, D] or per-camera [C, N, D]; with ``sh_degree`` SH coefficients
            [N, K, 3] or [C, N, K, 3] (gsplat's basis; colour = SH + 0.5, clamped at 0).
        viewmats: OpenCV world-to-camera matrices. [C, 4, 4]
        Ks: pinhole intrinsics in pixels (top-left pixel centre at 0.5). [C, 3, 3]
        width, height: image size in pixels.
        near_plane, far_plane: Gaussians whose camera depth is outside this range are culled.
        sh_degree: SH degree to evaluate, or None when ``colors`` are already features.
        backgrounds: colour added behind the Gaussians as ``T * background``. [C, D]
        render_mode: "RGB" features; "D" accumulated depth sum_i w_i z_i; "ED" expected depth (D / alpha);
            "RGB+D" / "RGB+ED" features with the depth as the last channel.
        packed: gsplat's packed layout (gsplat backend only).
        absgrad: also accumulate ``meta["means2d"].absgrad``, the sum over pixels of |d loss / d means2d|.
        rasterize_mode: "antialiased" scales opacities by the eps2d compensation (Mip-Splatting).
        eps2d: added to the diagonal of every projected covariance (pixels^2).
        radius_clip: Gaussians with a pixel radius <= this are skipped.
        backend: "gsplat" (CUDA kernels), "torch" (this module's reference), "auto" (gsplat on CUDA tensors).

    Returns:
        render_colors [C, H, W, D (+1)], render_alphas [C, H, W, 1] and gsplat's meta dict (with ``packed=False``:
        ``means2d`` [C, N, 2] (retain_grad it to read its gradient), ``radii`` [C, N] int32, ``depths`` [C, N],
        ``conics`` [C, N, 3], ``opacities`` [C, N], ``camera_ids`` / ``gaussian_ids`` None, ``tile_width``,
        ``tile_height``, ``tiles_per_gauss``, ``isect_ids``, ``flatten_ids``, ``isect_offsets``, ``width``,
        ``height``, ``tile_size``, ``n_cameras``).
    """
    if backend not in ("auto", "gsplat", "torch"):
        raise ValueError(f"rasterize_gaussians: unknown backend {backend!r}; use 'auto', 'gsplat' or 'torch'")
    _check_inputs(means, quats, scales, opacities, colors, viewmats, Ks, sh_degree, backgrounds, render_mode,
                  rasterize_mode)
    use_gsplat = backend == "gsplat" or (backend == "auto" and means.is_cuda)
    if use_gsplat:
        if not means.is_cuda:
            raise ValueError("rasterize_gaussians: backend='gsplat' needs CUDA tensors; use backend='auto' or 'torch'")
        from gsplat import rasterization

        return rasterization(
            means, quats, scales, opacities, colors, viewmats, Ks, width, height,
            near_plane=near_plane, far_plane=far_plane, radius_clip=radius_clip, eps2d=eps2d, sh_degree=sh_degree,
            packed=packed, tile_size=TILE_SIZE, backgrounds=backgrounds, render_mode=render_mode, absgrad=absgrad,
            rasterize_mode=rasterize_mode,
        )
    if packed:
        raise ValueError("rasterize_gaussians: packed=True needs the gsplat backend (CUDA); pass packed=False")
    return _rasterize_torch(
        means, quats, scales, opacities, colors, viewmats, Ks, width, height, near_plane, far_plane, sh_degree,
        backgrounds, render_mode, absgrad, rasterize_mode, eps2d, radius_clip,
    )


def _check_inputs(means, quats, scales, opacities, colors, viewmats, Ks, sh_degree, backgrounds, render_mode,
                  rasterize_mode) -> None:
    n, c = means.shape[0], viewmats.shape[0]
    expected = {"means": (means, (n, 3)), "quats": (quats, (n, 4)), "scales": (scales, (n, 3)),
                "opacities": (opacities, (n,)), "viewmats": (viewmats, (c, 4, 4)), "Ks": (Ks, (c, 3, 3))}
    for name, (tensor, shape) in expected.items():
        if tuple(tensor.shape) != shape:
            raise ValueError(f"rasterize_gaussians: {name} has shape {tuple(tensor.shape)}, expected {shape}")
    if sh_degree is None:
        ok = (colors.dim() == 2 and colors.shape[0] == n) or (colors.dim() == 3 and colors.shape[:2] == (c, n))
        if not ok:
            raise ValueError(f"rasterize_gaussians: colors has shape {tuple(colors.shape)}, expected [N, D] or "
                             "[C, N, D] without sh_degree")
    else:
        ok = (colors.dim() == 3 and colors.shape[0] == n and colors.shape[2] == 3) or (
            colors.dim() == 4 and colors.shape[:2] == (c, n) and colors.shape[3] == 3)
        if not ok or (sh_degree + 1) ** 2 > colors.shape[-2]:
            raise ValueError(f"rasterize_gaussians: colors has shape {tuple(colors.shape)}, expected SH "
                             f"[N, K, 3] or [C, N, K, 3] with K >= {(sh_degree + 1) ** 2} for sh_degree={sh_degree}")
    if render_mode not in ("RGB", "D", "ED", "RGB+D", "RGB+ED"):
        raise ValueError(f"rasterize_gaussians: unknown render_mode {render_mode!r}; use RGB, D, ED, RGB+D or RGB+ED")
    if rasterize_mode not in ("classic", "antialiased"):
        raise ValueError(f"rasterize_gaussians: unknown rasterize_mode {rasterize_mode!r}; use classic or antialiased")
    if backgrounds is not None and (backgrounds.dim() != 2 or backgrounds.shape[0] != c):
        raise ValueError(f"rasterize_gaussians: backgrounds has shape {tuple(backgrounds.shape)}, expected [C, D]")


def _rasterize_torch(means, quats, scales, opacities, colors, viewmats, Ks, width, height, near_plane, far_plane,
                     sh_degree, backgrounds, render_mode, absgrad, rasterize_mode, eps2d, radius_clip):
    """The pure-torch path of :func:`rasterize_gaussians` (same arguments, checked, packed=False)."""
    num_cameras = viewmats.shape[0]
    radii, means2d, depths, conics, compensations = _project(
        means, quats, scales, viewmats, Ks, width, height, eps2d, near_plane, far_plane, radius_clip,
        rasterize_mode == "antialiased")
    opacities = opacities.repeat(num_cameras, 1)  # [C, N]
    if compensations is not None:
        opacities = opacities * compensations
    meta: dict[str, Any] = {"camera_ids": None, "gaussian_ids": None, "radii": radii, "means2d": means2d,
                            "depths": depths, "conics": conics, "opacities": opacities}

    if sh_degree is None:
        features = colors.expand(num_cameras, -1, -1) if colors.dim() == 2 else colors  # [C, N, D]
    else:
        features = _sh_colors(sh_degree, means, colors, viewmats, radii)  # [C, N, 3]

    if render_mode in ("RGB+D", "RGB+ED"):
        features = torch.cat([features, depths[..., None]], dim=-1)
        if backgrounds is not None:
            backgrounds = torch.cat([backgrounds, backgrounds.new_zeros(num_cameras, 1)], dim=-1)
    elif render_mode in ("D", "ED"):
        features = depths[..., None]
        if backgrounds is not None:
            backgrounds = backgrounds.new_zeros(num_cameras, 1)

    render_colors, render_alphas, isect = _rasterize_to_pixels(
        means2d, conics, features, opacities, radii, depths, width, height, backgrounds, absgrad)
    meta.update(isect)
    meta.update({"width": width, "height": height, "tile_size": TILE_SIZE, "n_cameras": num_cameras})
    if render_mode in ("ED", "RGB+ED"):
        render_colors = torch.cat(
            [render_colors[..., :-1], render_colors[..., -1:] / render_alphas.clamp(min=1e-10)], dim=-1)
    return render_colors, render_alphas, meta


def _project(means, quats, scales, viewmats, Ks, width, height, eps2d, near_plane, far_plane, radius_clip,
             calc_compensations):
    """gsplat's ``fully_fused_projection`` (pinhole, packed=False) in torch.

    Returns radii [C, N] int32 (0 = culled), means2d [C, N, 2], depths [C, N], conics [C, N, 3] (upper triangle of
    the inverse blurred 2D covariance) and compensations [C, N] or None. Culled Gaussians get finite values and zero
    gradients.
    """
    from gsplat.cuda._torch_impl import _quat_scale_to_covar_preci

    covars, _ = _quat_scale_to_covar_preci(quats, scales, compute_preci=False)  # [N, 3, 3]
    rot = viewmats[:, :3, :3]  # [C, 3, 3]
    means_c = torch.einsum("cij,nj->cni", rot, means) + viewmats[:, None, :3, 3]  # [C, N, 3]
    covars_c = torch.einsum("cij,njk,clk->cnil", rot, covars, rot)  # [C, N, 3, 3]
    x, y, z = means_c.unbind(-1)  # [C, N]
    in_depth = (z >= near_plane) & (z <= far_plane)
    z_safe = torch.where(in_depth, z, torch.ones_like(z))

    fx, fy = Ks[:, 0, 0, None], Ks[:, 1, 1, None]  # [C, 1]
    cx, cy = Ks[:, 0, 2, None], Ks[:, 1, 2, None]
    lim_x_pos = (width - cx) / fx + 0.3 * (0.5 * width / fx)
    lim_x_neg = cx / fx + 0.3 * (0.5 * width / fx)
    lim_y_pos = (height - cy) / fy + 0.3 * (0.5 * height / fy)
    lim_y_neg = cy / fy + 0.3 * (0.5 * height / fy)
    rz = 1.0 / z_safe
    tx = z_safe * torch.clamp(x * rz, min=-lim_x_neg, max=lim_x_pos)
    ty = z_safe * torch.clamp(y * rz, min=-lim_y_neg, max=lim_y_pos)
    zero = torch.zeros_like(z)
    jac = torch.stack([fx * rz, zero, -fx * tx * rz * rz, zero, fy * rz, -fy * ty * rz * rz], -1)
    jac = jac.reshape(*z.shape, 2, 3)  # [C, N, 2, 3]
    cov2d = jac @ covars_c @ jac.transpose(-1, -2)  # [C, N, 2, 2]
    means2d = torch.stack([fx * x * rz + cx, fy * y * rz + cy], -1)  # [C, N, 2]

    a, b, d = cov2d[..., 0, 0], 0.5 * (cov2d[..., 0, 1] + cov2d[..., 1, 0]), cov2d[..., 1, 1]
    det_orig = a * d - b * b
    a, d = a + eps2d, d + eps2d
    det = a * d - b * b
    ok_det = det > 0
    det_safe = torch.where(ok_det, det, torch.ones_like(det))
    conics = torch.stack([d / det_safe, -b / det_safe, a / det_safe], -1)  # [C, N, 3]
    compensations = None
    if calc_compensations:
        ratio = det_orig / det_safe
        positive = ok_det & (ratio > 0)
        compensations = torch.where(positive, torch.sqrt(torch.where(positive, ratio, torch.ones_like(ratio))),
                                    torch.zeros_like(ratio))

    with torch.no_grad():
        half_trace = 0.5 * (a + d)
        v1 = half_trace + torch.sqrt(torch.clamp(half_trace * half_trace - det, min=0.01))
        radius = torch.ceil(3.0 * torch.sqrt(v1))
        u, v = means2d[..., 0], means2d[..., 1]
        inside = (u + radius > 0) & (u - radius < width) & (v + radius > 0) & (v - radius < height)
        valid = in_depth & ok_det & (radius > radius_clip) & inside
        radii = torch.where(valid, radius, torch.zeros_like(radius)).to(torch.int32)
    return radii, means2d, z, conics, compensations


def _sh_colors(sh_degree: int, means: Tensor, coeffs: Tensor, viewmats: Tensor, radii: Tensor) -> Tensor:
    """Colours [C, N, 3] from SH coefficients [(C,) N, K, 3] seen from each camera, as gsplat.rasterization."""
    from gsplat.cuda._torch_impl import _spherical_harmonics

    num_cameras = viewmats.shape[0]
    cam_centres = torch.inverse(viewmats)[:, :3, 3]  # [C, 3]
    dirs = means[None, :, :] - cam_centres[:, None, :]  # [C, N, 3]
    shs = coeffs.expand(num_cameras, -1, -1, -1) if coeffs.dim() == 3 else coeffs  # [C, N, K, 3]
    rgb = _spherical_harmonics(sh_degree, dirs, shs)  # [C, N, 3]
    rgb = torch.where((radii > 0)[..., None], rgb, torch.zeros_like(rgb))
    return torch.clamp_min(rgb + 0.5, 0.0)


class _ExpandWithAbsGrad(torch.autograd.Function):
    """Broadcast per-Gaussian means [T, G, 2] to pixels [T, P, G, 2]; the backward also adds the per-pixel absolute
    gradients into a [C * N, 2] buffer (gsplat's ``absgrad``)."""

    @staticmethod
    def forward(ctx, means: Tensor, num_pixels: int, buffer: Tensor, flat_ids: Tensor) -> Tensor:
        ctx.buffer = buffer
        ctx.save_for_backward(flat_ids)
        return means[:, None].expand(-1, num_pixels, -1, -1)

    @staticmethod
    def backward(ctx, grad: Tensor):
        (flat_ids,) = ctx.saved_tensors
        ctx.buffer.index_add_(0, flat_ids.reshape(-1), grad.abs().sum(1).reshape(-1, 2).to(ctx.buffer.dtype))
        return grad.sum(1), None, None, None


def _composite_chunk(means2d: Tensor, conics: Tensor, opacities: Tensor, colors: Tensor, gauss_ids: Tensor,
                     gauss_mask: Tensor, pixels: Tensor, trans_in: Tensor, flat_ids: Tensor | None = None,
                     absgrad_buffer: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Front-to-back compositing of G depth-sorted Gaussians over P pixels in each of T tiles.

    Args:
        means2d, conics, opacities, colors: one camera's [N, 2], [N, 3], [N], [N, D].
        gauss_ids: Gaussians of each tile, nearest first (padding anywhere masked out). [T, G]
        gauss_mask: False at padding. [T, G]
        pixels: pixel centres (x, y). [T, P, 2]
        trans_in: transmittance in front of these Gaussians. [T, P]
        flat_ids, absgrad_buffer: the [T, G] rows of a [C * N, 2] buffer that gets the absolute gradients (absgrad
            only).

    Returns:
        colour [T, P, D] added by these Gaussians and the transmittance behind them [T, P].
    """
    mean = means2d[gauss_ids]  # [T, G, 2]
    if absgrad_buffer is not None:
        mean = _ExpandWithAbsGrad.apply(mean, pixels.shape[1], absgrad_buffer, flat_ids)  # [T, P, G, 2]
    else:
        mean = mean[:, None]  # [T, 1, G, 2]
    delta = mean - pixels[:, :, None, :]  # [T, P, G, 2]
    conic = conics[gauss_ids][:, None]  # [T, 1, G, 3]
    dx, dy = delta[..., 0], delta[..., 1]
    sigma = 0.5 * (conic[..., 0] * dx * dx + conic[..., 2] * dy * dy) + conic[..., 1] * dx * dy  # [T, P, G]
    alpha = torch.clamp_max(opacities[gauss_ids][:, None] * torch.exp(-sigma), ALPHA_MAX)
    keep = gauss_mask[:, None] & (sigma >= 0) & (alpha >= ALPHA_MIN)
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    one_minus = 1.0 - alpha
    trans_excl = trans_in[..., None] * torch.cumprod(
        torch.cat([torch.ones_like(one_minus[..., :1]), one_minus[..., :-1]], dim=-1), dim=-1)  # [T, P, G]
    live = (trans_excl * one_minus > TRANSMITTANCE_MIN).detach()
    weights = torch.where(live, alpha * trans_excl, torch.zeros_like(alpha))  # [T, P, G]
    colour = torch.einsum("tpg,tgd->tpd", weights, colors[gauss_ids])  # [T, P, D]
    trans_out = trans_in * torch.where(live, one_minus, torch.ones_like(one_minus)).prod(-1)  # [T, P]
    return colour, trans_out


class _RecomputedComposite(torch.autograd.Function):
    """:func:`_composite_chunk` that keeps only its inputs and recomputes itself in the backward pass.

    (``torch.utils.checkpoint`` would do the same, but in this torch build it retains several [T, P, G] tensors per
    call.)
    """

    @staticmethod
    def forward(ctx, means2d, conics, opacities, colors, trans_in, gauss_ids, gauss_mask, pixels, flat_ids,
                absgrad_buffer):
        ctx.absgrad_buffer = absgrad_buffer
        ctx.save_for_backward(means2d, conics, opacities, colors, trans_in, gauss_ids, gauss_mask, pixels, flat_ids)
        return _composite_chunk(means2d, conics, opacities, colors, gauss_ids, gauss_mask, pixels, trans_in)

    @staticmethod
    def backward(ctx, grad_colour, grad_trans):
        means2d, conics, opacities, colors, trans_in, gauss_ids, gauss_mask, pixels, flat_ids = ctx.saved_tensors
        inputs = [t.detach().requires_grad_(True) for t in (means2d, conics, opacities, colors, trans_in)]
        with torch.enable_grad():
            colour, trans = _composite_chunk(*inputs[:4], gauss_ids, gauss_mask, pixels, inputs[4], flat_ids,
                                             ctx.absgrad_buffer)
        grads = torch.autograd.grad((colour, trans), inputs, (grad_colour, grad_trans), allow_unused=True)
        return (*grads, None, None, None, None, None)


def _tile_ranges(means2d: Tensor, radii: Tensor, tile_width: int, tile_height: int) -> tuple[Tensor, Tensor]:
    """gsplat's ``isect_tiles`` box: first and one-past-last tile (x, y) each Gaussian touches, [N, 2] int64 each."""
    centre = means2d.detach() / TILE_SIZE  # [N, 2]
    radius = (radii.to(centre.dtype) / TILE_SIZE)[:, None]  # [N, 1]
    limits = torch.tensor([tile_width, tile_height], device=means2d.device)
    lo = torch.minimum(torch.floor(centre - radius).clamp_min(0).long(), limits)
    hi = torch.minimum(torch.ceil(centre + radius).clamp_min(0).long(), limits)
    return lo, hi


def _intersect_tiles(means2d: Tensor, radii: Tensor, depths: Tensor, tile_width: int, tile_height: int
                     ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """One camera's (tile, Gaussian) intersections, as gsplat's ``isect_tiles`` sorts them.

    Args:
        means2d [N, 2], radii [N], depths [N]: the camera's projected Gaussians.

    Returns:
        tiles touched per Gaussian [N], the pairs' tile ids [M] and Gaussian ids [M] (grouped by tile, nearest first
        within a tile, ties in input order) and the number of Gaussians per tile [tile_width * tile_height].
    """
    lo, hi = _tile_ranges(means2d, radii, tile_width, tile_height)
    span = hi - lo  # [N, 2]
    counts = torch.where(radii > 0, span[:, 0] * span[:, 1], torch.zeros_like(span[:, 0]))  # [N]
    order = torch.argsort(torch.where(radii > 0, depths.detach(), torch.inf), stable=True)
    order = order[counts[order] > 0]
    pair_gauss = torch.repeat_interleave(order, counts[order])  # [M], nearest first
    first = torch.cumsum(counts[order], 0) - counts[order]
    rank = torch.arange(pair_gauss.numel(), device=means2d.device) - torch.repeat_interleave(first, counts[order])
    pair_tile = ((lo[pair_gauss, 1] + rank // span[pair_gauss, 0]) * tile_width
                 + lo[pair_gauss, 0] + rank % span[pair_gauss, 0])
    pair_tile, by_tile = torch.sort(pair_tile, stable=True)
    per_tile = torch.bincount(pair_tile, minlength=tile_width * tile_height)
    return counts, pair_tile, pair_gauss[by_tile], per_tile


def _chunk_plan(per_tile: Tensor, tile_pixels: int):
    """Split the work into chunks of at most :data:`PAIRS_PER_CHUNK` (pixel, Gaussian) pairs.

    Each tile's depth-sorted list is cut into segments of ``PAIRS_PER_CHUNK // tile_pixels`` Gaussians, processed
    front to back (the transmittance carries over); within a segment, tiles with similar counts share a chunk.
    Yields (tile ids [T], index of the segment's first Gaussian in each tile's list, G = slots per tile).
    """
    per_segment = max(1, PAIRS_PER_CHUNK // tile_pixels)
    max_count = int(per_tile.max().item()) if per_tile.numel() else 0
    for first in range(0, max_count, per_segment):
        remaining = (per_tile - first).clamp(min=0, max=per_segment)
        busy = torch.nonzero(remaining > 0)[:, 0]
        busy = busy[torch.argsort(remaining[busy], stable=True)]  # fewest first: little padding
        sizes = remaining[busy].tolist()
        begin = 0
        while begin < len(busy):
            end = begin + 1
            while end < len(busy) and (end + 1 - begin) * tile_pixels * sizes[end] <= PAIRS_PER_CHUNK:
                end += 1
            yield busy[begin:end], first, sizes[end - 1]
            begin = end


def _rasterize_to_pixels(means2d: Tensor, conics: Tensor, colors: Tensor, opacities: Tensor, radii: Tensor,
                         depths: Tensor, width: int, height: int, backgrounds: Tensor | None, absgrad: bool
                         ) -> tuple[Tensor, Tensor, dict[str, Any]]:
    """gsplat's ``isect_tiles`` + ``rasterize_to_pixels`` for [C, N, ...] inputs, chunked and checkpointed.

    Returns render_colors [C, H, W, D], render_alphas [C, H, W, 1] and the intersection meta fields.
    """
    num_cameras, num_gauss, channels = colors.shape
    device, dtype = means2d.device, means2d.dtype
    tile_width, tile_height = math.ceil(width / TILE_SIZE), math.ceil(height / TILE_SIZE)
    num_tiles, tile_pixels = tile_width * tile_height, TILE_SIZE * TILE_SIZE
    tile_n_bits = num_tiles.bit_length()
    need_grad = torch.is_grad_enabled() and any(
        t.requires_grad for t in (means2d, conics, colors, opacities))
    absgrad_buffer = None
    if absgrad:
        absgrad_buffer = torch.zeros(num_cameras * num_gauss, 2, device=device, dtype=dtype)
        means2d.absgrad = absgrad_buffer.view(num_cameras, num_gauss, 2)

    # pixel centres of every tile (pixel index + 0.5, the project's convention): [num_tiles, P, 2]
    local = torch.arange(tile_pixels, device=device)
    tile = torch.arange(num_tiles, device=device)
    px = (tile % tile_width)[:, None] * TILE_SIZE + (local % TILE_SIZE)[None] + OPENCV_TO_PIXEL_CENTRE
    py = (tile // tile_width)[:, None] * TILE_SIZE + (local // TILE_SIZE)[None] + OPENCV_TO_PIXEL_CENTRE
    all_pixels = torch.stack([px, py], -1).to(dtype)

    images, alphas, tiles_per_gauss, isect_ids, flatten_ids, tile_counts = [], [], [], [], [], []
    for cam in range(num_cameras):
        counts, pair_tile, pair_gauss, per_tile = _intersect_tiles(means2d[cam], radii[cam], depths[cam],
                                                                   tile_width, tile_height)
        tiles_per_gauss.append(counts.to(torch.int32))
        tile_counts.append(per_tile)
        depth_bits = depths[cam].detach().float().contiguous().view(torch.int32).to(torch.int64)
        isect_ids.append((cam << (32 + tile_n_bits)) | (pair_tile << 32) | depth_bits[pair_gauss])
        flatten_ids.append((cam * num_gauss + pair_gauss).to(torch.int32))

        colour_tiles = torch.zeros(num_tiles, tile_pixels, channels, device=device, dtype=colors.dtype)
        trans_tiles = torch.ones(num_tiles, tile_pixels, device=device, dtype=dtype)
        tile_start = torch.cumsum(per_tile, 0) - per_tile
        for tiles, first, num_slots in _chunk_plan(per_tile, tile_pixels):
            slot = torch.arange(num_slots, device=device)
            mask = slot[None] < (per_tile[tiles] - first)[:, None]  # [T, G]
            gauss_ids = pair_gauss[(tile_start[tiles] + first)[:, None] + torch.where(mask, slot[None], 0)]  # [T, G]
            flat_ids = cam * num_gauss + gauss_ids if absgrad_buffer is not None else None
            if need_grad:
                colour, trans = _RecomputedComposite.apply(
                    means2d[cam], conics[cam], opacities[cam], colors[cam], trans_tiles[tiles], gauss_ids, mask,
                    all_pixels[tiles], flat_ids, absgrad_buffer)
            else:
                colour, trans = _composite_chunk(means2d[cam], conics[cam], opacities[cam], colors[cam], gauss_ids,
                                                 mask, all_pixels[tiles], trans_tiles[tiles])
            colour_tiles = colour_tiles.index_add(0, tiles, colour)
            trans_tiles = trans_tiles.index_copy(0, tiles, trans)

        alpha_tiles = 1.0 - trans_tiles
        if backgrounds is not None:
            colour_tiles = colour_tiles + trans_tiles[..., None] * backgrounds[cam]
        images.append(_untile(colour_tiles, tile_width, tile_height, width, height))
        alphas.append(_untile(alpha_tiles[..., None], tile_width, tile_height, width, height))

    counts_all = torch.stack(tile_counts).reshape(num_cameras, tile_height, tile_width)
    offsets = (torch.cumsum(counts_all.flatten(), 0) - counts_all.flatten()).reshape_as(counts_all)
    isect = {
        "tile_width": tile_width, "tile_height": tile_height,
        "tiles_per_gauss": torch.stack(tiles_per_gauss), "isect_ids": torch.cat(isect_ids),
        "flatten_ids": torch.cat(flatten_ids), "isect_offsets": offsets.to(torch.int32),
    }
    return torch.stack(images), torch.stack(alphas), isect


def _untile(values: Tensor, tile_width: int, tile_height: int, width: int, height: int) -> Tensor:
    """[num_tiles, P, D] per-tile pixels -> [H, W, D] image."""
    channels = values.shape[-1]
    grid = values.reshape(tile_height, tile_width, TILE_SIZE, TILE_SIZE, channels).permute(0, 2, 1, 3, 4)
    return grid.reshape(tile_height * TILE_SIZE, tile_width * TILE_SIZE, channels)[:height, :width]
