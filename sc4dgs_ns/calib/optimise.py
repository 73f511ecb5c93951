"""Sparse bundle adjustment: robust Levenberg-Marquardt over per-frame poses, the H 3D points and a shared focal
(optionally one radial distortion term k1), with the point blocks eliminated by a Schur complement.

The reduced camera system is solved either directly (dense or sparse LU: exact, but its fill grows with the square
of the track length in frames, so long videos cost super-linear time) or by conjugate gradients on the implicit
Schur complement with a block-Jacobi preconditioner (``linear_solver="pcg"``: every product is a pass over the
observations, so an iteration costs time linear in their number; used for the all-frames stage of long videos).

Cameras are OpenCV world-to-camera ``x_cam = R x_world + t``; pixels use the project convention (top-left pixel
centre at 0.5, principal point fixed at ``(cx, cy)``). Projection with distortion::

    a, b = x / z, y / z;   s = 1 + k1 (a^2 + b^2);   u = f a s + cx;   v = f b s + cy
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve
from scipy.spatial.transform import Rotation


@dataclass
class Observations:
    """2D observations of the H shared points: one row per (frame, point) sighting."""

    frame: np.ndarray  # [M] int frame index
    point: np.ndarray  # [M] int point id in [0, H)
    uv: np.ndarray  # [M, 2] float pixels (pixel-centre convention)
    num_frames: int
    num_points: int

    def subset(self, keep: np.ndarray) -> "Observations":
        return Observations(self.frame[keep], self.point[keep], self.uv[keep], self.num_frames, self.num_points)


@dataclass
class Reconstruction:
    """Cameras + points + intrinsics being estimated."""

    R: np.ndarray  # [N, 3, 3] world-to-camera rotations
    t: np.ndarray  # [N, 3] world-to-camera translations
    points: np.ndarray  # [H, 3] world points
    focal_px: float
    k1: float = 0.0
    cx: float = 0.0
    cy: float = 0.0

    def copy(self) -> "Reconstruction":
        return Reconstruction(self.R.copy(), self.t.copy(), self.points.copy(), self.focal_px, self.k1, self.cx,
                              self.cy)


@dataclass
class BundleOptions:
    """What bundle adjustment refines and how."""

    refine_focal: bool = True
    refine_k1: bool = False
    refine_translation: bool = True
    translation_prior: float = 0.0  # weight on ||t||^2 (pulls translations to 0; for rotation-dominant video)
    loss: str = "huber"  # "huber", "cauchy" or "l2"
    loss_scale_px: float = 1.0
    max_iterations: int = 50
    rel_tol: float = 1e-6
    fixed_frames: tuple[int, ...] = field(default_factory=tuple)
    linear_solver: str = "direct"  # "direct" (dense/sparse LU of the reduced camera system) or "pcg"
    pcg_rtol: float = 1e-2  # pcg: relative residual at which conjugate gradients stop (an inexact LM step)
    pcg_max_iterations: int = 50  # pcg: most conjugate-gradient iterations per linear solve (bounds its time)


@dataclass
class BundleReport:
    cost: float  # final robust cost (sum over observations)
    initial_cost: float
    iterations: int
    residuals_px: np.ndarray  # [M] reprojection error norms
    linear_iterations: int = 0  # pcg: conjugate-gradient iterations summed over all linear solves


def project(rec: Reconstruction, obs: Observations) -> tuple[np.ndarray, np.ndarray]:
    """Projected pixels [M, 2] and camera depth [M] of every observation."""
    cam = np.einsum("mij,mj->mi", rec.R[obs.frame], rec.points[obs.point]) + rec.t[obs.frame]
    z = cam[:, 2]
    safe_z = np.where(np.abs(z) < 1e-9, 1e-9, z)
    ab = cam[:, :2] / safe_z[:, None]
    s = 1.0 + rec.k1 * (ab ** 2).sum(1)
    return rec.focal_px * ab * s[:, None] + np.array([rec.cx, rec.cy]), z


def robust_cost(err: np.ndarray, loss: str, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-observation robust cost rho(e) and IRLS weight rho'(e^2) for error norms ``err`` [M]."""
    if loss == "l2":
        return err ** 2, np.ones_like(err)
    if loss == "huber":
        inlier = err <= scale
        return np.where(inlier, err ** 2, 2 * scale * err - scale ** 2), np.where(inlier, 1.0, scale / np.maximum(err, 1e-12))
    if loss == "cauchy":
        q = (err / scale) ** 2
        return scale ** 2 * np.log1p(q), 1.0 / (1.0 + q)
    raise ValueError(f"unknown loss {loss!r}")


def total_cost(rec: Reconstruction, obs: Observations, options: BundleOptions) -> tuple[float, np.ndarray]:
    uv, z = project(rec, obs)
    err = np.linalg.norm(uv - obs.uv, axis=1)
    rho, _ = robust_cost(err, options.loss, options.loss_scale_px)
    behind = z <= 1e-6
    rho = np.where(behind, 1e4, rho)  # a point behind its camera costs a large constant
    prior = options.translation_prior * float((rec.t ** 2).sum())
    return float(rho.sum() + prior), err


def _jacobian_blocks(rec: Reconstruction, obs: Observations):
    """Residuals [M, 2] and Jacobian blocks: d/d(omega) [M, 2, 3], d/dt [M, 2, 3], d/dX [M, 2, 3], d/df, d/dk1 [M, 2]."""
    R = rec.R[obs.frame]  # [M, 3, 3]
    rx = np.einsum("mij,mj->mi", R, rec.points[obs.point])  # [M, 3]
    cam = rx + rec.t[obs.frame]
    z = np.where(np.abs(cam[:, 2]) < 1e-9, 1e-9, cam[:, 2])
    a, b = cam[:, 0] / z, cam[:, 1] / z
    r2 = a * a + b * b
    s = 1.0 + rec.k1 * r2
    f, k1 = rec.focal_px, rec.k1
    uv = np.stack([f * a * s + rec.cx, f * b * s + rec.cy], 1)
    D = f * np.stack([np.stack([s + 2 * k1 * a * a, 2 * k1 * a * b], 1),
                      np.stack([2 * k1 * a * b, s + 2 * k1 * b * b], 1)], 1)  # [M, 2, 2] d(u, v)/d(a, b)
    zeros = np.zeros_like(z)
    Nm = np.stack([np.stack([1 / z, zeros, -a / z], 1), np.stack([zeros, 1 / z, -b / z], 1)], 1)  # [M, 2, 3]
    P = D @ Nm  # [M, 2, 3] d(u, v)/d(x_cam)
    skew = np.zeros((len(z), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -rx[:, 2], rx[:, 1], -rx[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = rx[:, 2], -rx[:, 1], rx[:, 0]
    J_rot = -P @ skew  # left perturbation exp(omega) R
    J_pt = P @ R
    J_f = np.stack([a * s, b * s], 1)
    J_k1 = f * np.stack([a * r2, b * r2], 1)
    return uv - obs.uv, cam[:, 2], J_rot, P, J_pt, J_f, J_k1


def bundle_adjust(rec: Reconstruction, obs: Observations, options: BundleOptions) -> tuple[Reconstruction, BundleReport]:
    """Robust LM bundle adjustment; returns the refined reconstruction (a copy) and a report."""
    rec = rec.copy()
    n, h, m = len(rec.R), len(rec.points), len(obs.frame)
    cam_dim = 6 if options.refine_translation else 3
    intr = [name for name, on in (("f", options.refine_focal), ("k1", options.refine_k1)) if on]
    free_cam = np.ones(n, bool)
    free_cam[list(options.fixed_frames)] = False
    cam_col = -np.ones(n, np.int64)
    cam_col[free_cam] = np.arange(free_cam.sum()) * cam_dim
    cost, _ = total_cost(rec, obs, options)
    initial_cost, lam, it, linear_iterations = cost, 1e-3, 0, 0
    for it in range(1, options.max_iterations + 1):
        res, z, J_rot, J_t, J_pt, J_f, J_k1 = _jacobian_blocks(rec, obs)
        err = np.linalg.norm(res, axis=1)
        _, w = robust_cost(err, options.loss, options.loss_scale_px)
        w = np.where(z > 1e-6, w, 0.0)
        sw = np.sqrt(w)[:, None]
        blocks = [J_rot] + ([J_t] if options.refine_translation else [])
        Jc = np.concatenate(blocks, 2) * sw[:, :, None]  # [M, 2, cam_dim]
        Ji = np.stack([J_f if name == "f" else J_k1 for name in intr], 2) if intr else np.zeros((m, 2, 0))
        Ji = Ji * sw[:, :, None]  # [M, 2, q] intrinsics Jacobian
        prior = np.zeros(cam_dim)  # [cam_dim] diagonal of the translation prior, and its gradient [K, cam_dim]
        prior_grad = np.zeros((int(free_cam.sum()), cam_dim))
        if options.refine_translation:
            prior[3:] = options.translation_prior
            prior_grad[:, 3:] = options.translation_prior * rec.t[free_cam]
        ok = free_cam[obs.frame]
        base = int(free_cam.sum()) * cam_dim
        schur = _ImplicitSchur if options.linear_solver == "pcg" else _DirectSchur
        system = schur(Jc * ok[:, None, None], Ji, J_pt * sw[:, :, None], res * sw,
                       np.where(ok, cam_col[obs.frame] // cam_dim, 0), int(free_cam.sum()), obs.point, h, prior,
                       prior_grad)
        improved = False
        while lam < 1e10:
            dc, dp = system.solve(lam, options)
            cand = _apply_step(rec, dc, dp, free_cam, cam_col, cam_dim, intr, base)
            new_cost, _ = total_cost(cand, obs, options)
            if np.isfinite(new_cost) and new_cost < cost:
                rel = (cost - new_cost) / max(cost, 1e-12)
                rec, cost, lam = cand, new_cost, max(lam / 3, 1e-7)
                improved = True
                break
            lam *= 4
        linear_iterations += system.iterations
        if not improved or rel < options.rel_tol:
            break
    _, err = total_cost(rec, obs, options)
    return rec, BundleReport(cost=cost, initial_cost=initial_cost, iterations=it, residuals_px=err,
                             linear_iterations=linear_iterations)


def _sparse_jacobians(Jc: np.ndarray, Ji: np.ndarray, Jp: np.ndarray, cam: np.ndarray, num_cams: int,
                      point: np.ndarray, num_points: int) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Camera-side (poses, then intrinsics) [2M, K c + q] and point [2M, 3H] Jacobians as sparse matrices."""
    m, c, q = len(cam), Jc.shape[2], Ji.shape[2]
    rows2 = np.arange(2 * m).reshape(m, 2)
    rows = np.concatenate([np.repeat(rows2[:, :, None], c, 2).reshape(-1),
                           np.repeat(rows2[:, :, None], q, 2).reshape(-1)])
    cols = np.concatenate([np.broadcast_to(cam[:, None, None] * c + np.arange(c), (m, 2, c)).reshape(-1),
                           np.broadcast_to(num_cams * c + np.arange(q), (m, 2, q)).reshape(-1)])
    Jcs = sp.csr_matrix((np.concatenate([Jc.reshape(-1), Ji.reshape(-1)]), (rows, cols)),
                        shape=(2 * m, num_cams * c + q))
    pcols = np.broadcast_to(point[:, None, None] * 3 + np.arange(3), (m, 2, 3)).reshape(-1)
    Jps = sp.csr_matrix((Jp.reshape(-1), (np.repeat(rows2, 3, 1).reshape(-1), pcols)), shape=(2 * m, 3 * num_points))
    return Jcs, Jps


class _DirectSchur:
    """Reduced camera system of one LM iteration, formed explicitly (dense or sparse) and solved by LU."""

    def __init__(self, Jc: np.ndarray, Ji: np.ndarray, Jp: np.ndarray, r: np.ndarray, cam: np.ndarray,
                 num_cams: int, point: np.ndarray, num_points: int, prior: np.ndarray, prior_grad: np.ndarray):
        # Jc [M, 2, c] pose Jacobian (zero for fixed frames), Ji [M, 2, q] intrinsics, Jp [M, 2, 3] point,
        # r [M, 2] weighted residuals, cam [M] free-camera index, point [M]; prior [c] diagonal added per camera,
        # prior_grad [K, c] its gradient
        c, q, h = Jc.shape[2], Ji.shape[2], num_points
        nc = num_cams * c + q
        self.iterations, self.nc, self.h = 0, nc, h
        Jcs, Jps = _sparse_jacobians(Jc, Ji, Jp, cam, num_cams, point, num_points)
        diag_prior = np.concatenate([np.tile(prior, num_cams), np.zeros(q)])
        self.U = (Jcs.T @ Jcs).tocsr() + sp.diags(diag_prior)
        self.gc = Jcs.T @ r.reshape(-1) + np.concatenate([prior_grad.reshape(-1), np.zeros(q)])
        self.V = np.zeros((h, 3, 3))
        np.add.at(self.V, point, np.einsum("mki,mkj->mij", Jp, Jp))
        self.gp = np.zeros((h, 3))
        np.add.at(self.gp, point, np.einsum("mki,mk->mi", Jp, r))
        self.Wm = (Jcs.T @ Jps).tocsr()  # W = Jc^T Jp [nc, 3H]
        # dense reduced camera system when its products cost less than ~30x the sparse ones (long tracks, few points)
        track_len = np.bincount(point, minlength=h)
        self.dense = (nc * nc * 3.0 * h < 30 * 3.0 * float(((c * track_len) ** 2).sum())
                      and nc * 3 * h <= 8_000_000)
        if self.dense:
            self.Wd = self.Wm.toarray().reshape(nc, h, 3)
            self.Ud0 = self.U.toarray()

    def solve(self, lam: float, options: BundleOptions) -> tuple[np.ndarray, np.ndarray]:
        """Camera step [nc] and point step [H, 3] for damping ``lam``."""
        nc, h, U, gc, V, gp, Wm = self.nc, self.h, self.U, self.gc, self.V, self.gp, self.Wm
        Vd = V + lam * (np.einsum("hii->hi", V)[:, :, None] * np.eye(3) + 1e-9 * np.eye(3))
        Vinv = np.linalg.inv(Vd)  # [H, 3, 3]
        if self.dense:
            Wd, Ud0 = self.Wd, self.Ud0
            WV = np.matmul(Wd.transpose(1, 0, 2), Vinv).transpose(1, 0, 2).reshape(nc, 3 * h)
            S = Ud0 + np.diag(lam * (np.diag(Ud0) + 1e-9)) - WV @ Wd.reshape(nc, 3 * h).T
            rhs = -gc + WV @ gp.reshape(-1)
            dc = np.linalg.solve(S, rhs) if nc > 0 else np.zeros(0)
            Wt_dc = (dc @ Wd.reshape(nc, 3 * h)).reshape(h, 3)
        else:
            Ud = U + sp.diags(lam * (U.diagonal() + 1e-9))
            Vinv_s = sp.bsr_matrix((Vinv, np.arange(h), np.arange(h + 1)), shape=(3 * h, 3 * h)).tocsr()
            WVs = Wm @ Vinv_s
            S = (Ud - WVs @ Wm.T).tocsc()
            rhs = -gc + WVs @ gp.reshape(-1)
            dc = np.atleast_1d(spsolve(S, rhs)) if nc > 0 else np.zeros(0)
            Wt_dc = (Wm.T @ dc).reshape(h, 3)
        return dc, np.einsum("hij,hj->hi", Vinv, -gp - Wt_dc)


class _ImplicitSchur:
    """Reduced camera system ``S = U - W V^-1 W^T`` of one LM iteration, never formed: conjugate gradients apply it
    through the sparse Jacobians (``S x = Jc^T (I - Jp V^-1 Jp^T) Jc x``, time linear in the observations per
    product), preconditioned by its camera diagonal blocks and its intrinsics block."""

    def __init__(self, Jc: np.ndarray, Ji: np.ndarray, Jp: np.ndarray, r: np.ndarray, cam: np.ndarray,
                 num_cams: int, point: np.ndarray, num_points: int, prior: np.ndarray, prior_grad: np.ndarray):
        # arguments as for _DirectSchur
        m, c, q, h = len(r), Jc.shape[2], Ji.shape[2], num_points
        self.K, self.c, self.q, self.h, self.point, self.iterations = num_cams, c, q, h, point, 0
        self.Jcs, self.Jps = _sparse_jacobians(Jc, Ji, Jp, cam, num_cams, point, num_points)
        Af = sp.csr_matrix((np.ones(m), (cam, np.arange(m))), shape=(num_cams, m))  # sums per camera
        Ap = sp.csr_matrix((np.ones(m), (point, np.arange(m))), shape=(h, m))  # sums per point
        self.prior = np.concatenate([np.tile(prior, num_cams), np.zeros(q)])  # [K c + q]
        self.gc = self.Jcs.T @ r.reshape(-1) + np.concatenate([prior_grad.reshape(-1), np.zeros(q)])  # [K c + q]
        self.gp = (self.Jps.T @ r.reshape(-1)).reshape(h, 3)
        self.V = (Ap @ np.einsum("mki,mkj->mij", Jp, Jp).reshape(m, 9)).reshape(h, 3, 3)
        # diagonal blocks of U (cameras [K, c, c], intrinsics [q, q]) and the per-observation blocks of W
        self.Ucc = (Af @ np.einsum("mkc,mkd->mcd", Jc, Jc).reshape(m, c * c)).reshape(num_cams, c, c) + np.diag(prior)
        self.Uqq = np.einsum("mkq,mkp->qp", Ji, Ji)
        self.B = np.einsum("mkc,mkj->mcj", Jc, Jp)  # [M, c, 3]
        self.Bq = (Ap @ np.einsum("mkq,mkj->mqj", Ji, Jp).reshape(m, q * 3)).reshape(h, q, 3)  # [H, q, 3]
        self.Af = Af

    def solve(self, lam: float, options: BundleOptions) -> tuple[np.ndarray, np.ndarray]:
        """Camera step [K c + q] and point step [H, 3] for damping ``lam``."""
        from scipy.sparse.linalg import LinearOperator, cg

        K, c, q, h, Jcs, Jps = self.K, self.c, self.q, self.h, self.Jcs, self.Jps
        Vd = self.V + lam * (np.einsum("hii->hi", self.V)[:, :, None] * np.eye(3) + 1e-9 * np.eye(3))
        Vinv = np.linalg.inv(Vd)  # [H, 3, 3]
        damp_c = lam * (np.einsum("kii->ki", self.Ucc) + 1e-9)  # [K, c]
        damp_q = lam * (np.diag(self.Uqq) + 1e-9)  # [q]
        diagonal = np.concatenate([damp_c.reshape(-1), damp_q]) + self.prior

        def point_solve(y: np.ndarray) -> np.ndarray:  # V^-1 Jp^T y for y [2M] -> [3H]
            return np.einsum("hij,hj->hi", Vinv, (Jps.T @ y).reshape(h, 3)).reshape(-1)

        def apply(x: np.ndarray) -> np.ndarray:
            y = Jcs @ x
            return Jcs.T @ (y - Jps @ point_solve(y)) + diagonal * x

        # block-Jacobi preconditioner: the camera blocks and the intrinsics block of S
        BV = np.einsum("mcj,mjk->mck", self.B, Vinv[self.point])  # [M, c, 3]
        Scc = self.Ucc - (self.Af @ np.einsum("mck,mdk->mcd", BV, self.B).reshape(-1, c * c)).reshape(K, c, c)
        Pcc = np.linalg.inv(Scc + damp_c[:, :, None] * np.eye(c))  # [K, c, c]
        Sqq = self.Uqq - np.einsum("hqj,hjk,hpk->qp", self.Bq, Vinv, self.Bq) + np.diag(damp_q)
        Pqq = np.linalg.inv(Sqq) if q else np.zeros((0, 0))

        def precondition(x: np.ndarray) -> np.ndarray:
            xc = np.einsum("kij,kj->ki", Pcc, x[: K * c].reshape(K, c)).reshape(-1)
            return np.concatenate([xc, Pqq @ x[K * c:]])

        size = K * c + q
        rhs = -self.gc + Jcs.T @ (Jps @ np.einsum("hij,hj->hi", Vinv, self.gp).reshape(-1))
        count = [0]

        def counted(_) -> None:
            count[0] += 1

        dc, _ = cg(LinearOperator((size, size), matvec=apply), rhs, rtol=options.pcg_rtol,
                   maxiter=options.pcg_max_iterations, M=LinearOperator((size, size), matvec=precondition),
                   callback=counted)
        self.iterations += count[0]
        Wt_dc = (Jps.T @ (Jcs @ dc)).reshape(h, 3)
        return dc, np.einsum("hij,hj->hi", Vinv, -self.gp - Wt_dc)


def _apply_step(rec: Reconstruction, dc: np.ndarray, dp: np.ndarray, free_cam: np.ndarray, cam_col: np.ndarray,
                cam_dim: int, intr: list[str], base: int) -> Reconstruction:
    out = rec.copy()
    idx = np.flatnonzero(free_cam)
    steps = dc[: base].reshape(-1, cam_dim)
    out.R[idx] = Rotation.from_rotvec(steps[:, :3]).as_matrix() @ rec.R[idx]
    if cam_dim == 6:
        out.t[idx] = rec.t[idx] + steps[:, 3:]
    out.points = rec.points + dp
    for k, name in enumerate(intr):
        if name == "f":
            out.focal_px = rec.focal_px + dc[base + k]
        else:
            out.k1 = rec.k1 + dc[base + k]
    return out
