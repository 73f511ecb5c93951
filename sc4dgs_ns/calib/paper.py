"""Paper mode: the SC-4DGS self-calibration as published, a joint Adam optimisation from random initialisation of
per-frame quaternions + translations, one shared focal and the H 3D points (7N + 1 + 3H parameters) on

    projection MSE + MSE of the pairwise 2D distances within each frame (projected vs tracked) + ReLU(-depth).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from sc4dgs_ns.calib.config import PaperConfig
from sc4dgs_ns.calib.optimise import Observations
from sc4dgs_ns.calib.solve import SolveResult
from sc4dgs_ns.geometry import make_w2c, quat_to_rotmat


def paper_losses(quat: torch.Tensor, trans: torch.Tensor, focal: torch.Tensor, points: torch.Tensor,
                 uv: torch.Tensor, ids: torch.Tensor, valid: torch.Tensor, cx: float, cy: float):
    """The three loss terms.

    Args:
        quat, trans: [N, 4] (wxyz), [N, 3] world-to-camera; focal: [] pixels; points: [H, 3].
        uv: [N, tau, 2] tracked pixels; ids: [N, tau] point ids (clamped to >= 0); valid: [N, tau] bool.
    """
    R = quat_to_rotmat(quat)  # [N, 3, 3]
    cam = torch.einsum("nij,ntj->nti", R, points[ids]) + trans[:, None]  # [N, tau, 3]
    z = cam[..., 2]
    zs = torch.where(z.abs() < 1e-6, torch.full_like(z, 1e-6), z)
    proj = focal * cam[..., :2] / zs[..., None] + torch.tensor([cx, cy], dtype=cam.dtype)
    w = valid.to(cam.dtype)
    count = w.sum().clamp_min(1)
    proj_mse = (((proj - uv) ** 2).sum(-1) * w).sum() / count
    d_proj = torch.cdist(proj, proj)  # [N, tau, tau]
    d_track = torch.cdist(uv, uv)
    pw = w[:, :, None] * w[:, None, :]
    dist_mse = (((d_proj - d_track) ** 2) * pw).sum() / pw.sum().clamp_min(1)
    depth = (torch.relu(-z) * w).sum() / count
    return proj_mse, dist_mse, depth, proj


def paper_solve(obs: Observations, points_2d: np.ndarray, point_ids: np.ndarray, width: int, height: int,
                config: PaperConfig, progress=None) -> SolveResult:
    """Run the paper's joint optimisation; ``progress(step)`` (optional) is called every iteration."""
    tic = time.perf_counter()
    gen = torch.Generator().manual_seed(config.seed)
    n, h = obs.num_frames, obs.num_points
    cx, cy = width / 2.0, height / 2.0
    dtype = torch.float32
    valid_np = (np.asarray(point_ids) >= 0) & (np.asarray(points_2d) >= 0).all(-1)
    uv = torch.as_tensor(np.where(valid_np[..., None], points_2d, 0.0), dtype=dtype)
    ids = torch.as_tensor(np.where(valid_np, point_ids, 0), dtype=torch.long)
    valid = torch.as_tensor(valid_np)
    quat = torch.tensor([1.0, 0, 0, 0], dtype=dtype).repeat(n, 1) + config.init_noise * torch.randn(
        n, 4, generator=gen, dtype=dtype)
    trans = config.init_noise * torch.randn(n, 3, generator=gen, dtype=dtype)
    points = torch.rand(h, 3, generator=gen, dtype=dtype) * torch.tensor([2.0, 2.0, 2.0], dtype=dtype) + torch.tensor(
        [-1.0, -1.0, 1.0], dtype=dtype)
    focal = torch.tensor(config.focal_init_factor * width, dtype=dtype)
    params = [p.requires_grad_() for p in (quat, trans, focal, points)]
    opt = torch.optim.Adam([{"params": [quat], "lr": config.lr_quat}, {"params": [trans], "lr": config.lr_trans},
                            {"params": [focal], "lr": config.lr_focal}, {"params": [points], "lr": config.lr_points}])
    history = []
    for step in range(config.iterations):
        opt.zero_grad()
        proj_mse, dist_mse, depth, _ = paper_losses(quat, trans, focal, points, uv, ids, valid, cx, cy)
        loss = proj_mse + config.distance_weight * dist_mse + config.depth_weight * depth
        loss.backward()
        opt.step()
        if step % config.log_every == 0 or step == config.iterations - 1:
            history.append({"step": step, "loss": loss.item(), "projection_mse": proj_mse.item(),
                            "distance_mse": dist_mse.item(), "depth": depth.item()})
        if progress is not None:
            progress(step)
    del params
    with torch.no_grad():
        R = quat_to_rotmat(quat).numpy()
        t = trans.numpy().copy()
        X = points.numpy().copy()
        f = focal.item()
    cam = np.einsum("mij,mj->mi", R[obs.frame], X[obs.point]) + t[obs.frame]
    z = cam[:, 2]
    proj = f * cam[:, :2] / np.where(np.abs(z) < 1e-9, 1e-9, z)[:, None] + [cx, cy]
    err = np.linalg.norm(proj - obs.uv, axis=1)
    seen = np.bincount(obs.point, minlength=h) > 0
    return SolveResult(w2c=make_w2c(R, t), focal_px=f, k1=0.0, cx=cx, cy=cy, points=np.where(seen[:, None], X, 0.0),
                       point_valid=seen, obs_error_px=err, obs_inlier=np.ones(len(err), bool), motion="unknown",
                       message=f"paper mode: {config.iterations} Adam iterations from random initialisation",
                       timings_s={"optimise": time.perf_counter() - tic}, loss_history=history)
