"""Camera accuracy against a reference: Umeyama Sim3 alignment of camera centres, ATE, RPE, absolute rotation
error and focal error, with predictions/references read from ``transforms.json`` or a COLMAP model.

Conventions (as in the evo / DROID-SLAM evaluations):

* The prediction is aligned to the reference by the Sim3 ``(s, R, t)`` minimising ``sum ||ref_c - (s R pred_c + t)||^2``
  over camera centres (Umeyama 1991). When the reference centres do not move (rotation-only or static video) the
  centres fix no rotation: the alignment rotation then comes from the camera orientations (chordal L2 mean of
  ``R_ref^T R_pred``), the scale is 1 and the translation matches the centroids.
* ATE = RMSE of the aligned camera centres (reference units).
* RPE between consecutive frames (delta = 1) on the aligned trajectory: relative motion ``E_i = (Q_i^-1 Q_{i+1})^-1
  (P_i^-1 P_{i+1})`` of camera-to-world poses; RPE-translation = RMSE of ``||trans(E_i)||`` (reference units),
  RPE-rotation = angle of ``rot(E_i)`` in degrees (mean and median reported).
* Absolute rotation error = angle of ``R_ref,i^T R_a R_pred,i`` per frame (c2w rotations, degrees), where ``R_a`` is
  the best global rotation between the two sets of orientations (chordal L2 mean of ``R_ref,i R_pred,i^T``), so it
  does not depend on how well the centres fix the alignment (they fix nothing under pure rotation).
* Focal relative error = ``|f_pred - f_ref| / f_ref`` (after rescaling f_pred when the image sizes differ).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sc4dgs_ns.cameras_io import CameraSet, read_colmap_model, read_transforms_json
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.geometry import invert_rigid


def umeyama_sim3(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares Sim3 ``dst ~ s R src + t`` for points ``src``, ``dst`` [P, 3]; returns (s, R [3, 3], t [3])."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = float((xs ** 2).sum() / len(src))
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale and var_s > 0 else 1.0
    return s, R, mu_d - s * R @ mu_s


def rotation_angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angle(s) in degrees of ``R`` [..., 3, 3]."""
    from scipy.spatial.transform import Rotation

    R = np.asarray(R, float)
    flat = Rotation.from_matrix(R.reshape(-1, 3, 3)).magnitude()  # accurate near 0 (unlike arccos of the trace)
    return np.degrees(flat).reshape(R.shape[:-2])


def _mean_rotation(Rs: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(Rs.sum(0))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ S @ Vt


@dataclass
class CameraMetrics:
    """Accuracy of predicted cameras against the reference (see the module docstring for conventions)."""

    num_frames: int
    ate: float  # RMSE of aligned centres, reference units
    ate_relative: float  # ate / extent of the reference trajectory (largest bounding-box side), nan if static
    rpe_translation: float  # RMSE, reference units
    rpe_rotation_deg_mean: float
    rpe_rotation_deg_median: float
    rotation_error_deg_median: float  # absolute, after alignment
    rotation_error_deg_mean: float
    focal_relative_error: float
    sim3_scale: float
    degenerate_alignment: bool  # reference centres (nearly) coincide: rotation-based alignment used

    def to_dict(self) -> dict:
        return {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in asdict(self).items()}


def align_cameras(pred_c2w: np.ndarray, ref_c2w: np.ndarray, degenerate_tol: float = 1e-6
                  ) -> tuple[np.ndarray, float, bool]:
    """Sim3-align predicted camera-to-world poses [N, 4, 4] to the reference; returns (aligned c2w, scale,
    degenerate)."""
    pc, rc = pred_c2w[:, :3, 3], ref_c2w[:, :3, 3]
    ref_extent = float(np.ptp(rc, axis=0).max()) if len(rc) else 0.0
    pred_extent = float(np.ptp(pc, axis=0).max()) if len(pc) else 0.0
    ref_scale = max(float(np.abs(rc).max()), 1.0)
    degenerate = ref_extent <= degenerate_tol * ref_scale or pred_extent <= degenerate_tol * max(
        float(np.abs(pc).max()), 1.0) or len(pc) < 3
    if not degenerate:
        s, R, t = umeyama_sim3(pc, rc)
        # a collinear trajectory leaves the rotation about its line free: fall back when the fit is rank-deficient
        for c in (pc, rc):
            sv = np.linalg.svd(c - c.mean(0), compute_uv=False)
            degenerate |= bool(sv[1] <= 1e-3 * sv[0])
    if degenerate:
        R = _mean_rotation(ref_c2w[:, :3, :3] @ np.swapaxes(pred_c2w[:, :3, :3], 1, 2))
        s = float(np.linalg.norm(rc - rc.mean(0), axis=1).mean() / max(np.linalg.norm(pc - pc.mean(0), axis=1).mean(),
                                                                       1e-12)) if pred_extent > 0 and ref_extent > 0 else 1.0
        t = rc.mean(0) - s * R @ pc.mean(0)
    aligned = pred_c2w.copy()
    aligned[:, :3, :3] = R @ pred_c2w[:, :3, :3]
    aligned[:, :3, 3] = s * pc @ R.T + t
    return aligned, s, degenerate


def camera_metrics(pred: CameraSet, ref: CameraSet) -> CameraMetrics:
    """All metrics for predicted vs reference cameras (same frames, same order)."""
    if len(pred) != len(ref):
        raise InputError(f"prediction has {len(pred)} frames but the reference has {len(ref)}; give the same frames")
    pred_c2w, ref_c2w = invert_rigid(np.asarray(pred.w2c, float)), invert_rigid(np.asarray(ref.w2c, float))
    aligned, s, degenerate = align_cameras(pred_c2w, ref_c2w)
    rc = ref_c2w[:, :3, 3]
    ate = float(np.sqrt(np.mean(np.sum((aligned[:, :3, 3] - rc) ** 2, 1))))
    extent = float(np.ptp(rc, axis=0).max())
    if len(pred) > 1:
        rel_p = invert_rigid(aligned[:-1]) @ aligned[1:]
        rel_q = invert_rigid(ref_c2w[:-1]) @ ref_c2w[1:]
        E = invert_rigid(rel_q) @ rel_p
        rpe_t = float(np.sqrt(np.mean(np.sum(E[:, :3, 3] ** 2, 1))))
        rpe_r = rotation_angle_deg(E[:, :3, :3])
    else:
        rpe_t, rpe_r = 0.0, np.zeros(1)
    R_a = _mean_rotation(ref_c2w[:, :3, :3] @ np.swapaxes(pred_c2w[:, :3, :3], 1, 2))
    rot_err = rotation_angle_deg(np.swapaxes(ref_c2w[:, :3, :3], 1, 2) @ R_a @ pred_c2w[:, :3, :3])
    size_ratio = ref.width / pred.width if pred.width and ref.width else 1.0
    f_pred = float(np.mean(pred.fx)) * size_ratio
    f_ref = float(np.mean(ref.fx))
    return CameraMetrics(
        num_frames=len(pred), ate=ate, ate_relative=ate / extent if extent > 1e-9 else float("nan"),
        rpe_translation=rpe_t, rpe_rotation_deg_mean=float(rpe_r.mean()),
        rpe_rotation_deg_median=float(np.median(rpe_r)), rotation_error_deg_median=float(np.median(rot_err)),
        rotation_error_deg_mean=float(rot_err.mean()), focal_relative_error=abs(f_pred - f_ref) / f_ref,
        sim3_scale=s, degenerate_alignment=degenerate,
    )


def read_cameras(path: str | Path) -> CameraSet:
    """A transforms.json file, or a COLMAP model folder."""
    path = Path(path)
    if path.is_dir():
        if (path / "transforms.json").exists() and not (path / "images.bin").exists():
            return read_transforms_json(path / "transforms.json")
        return read_colmap_model(path)[0]
    if path.suffix == ".json":
        return read_transforms_json(path)
    raise InputError(f"{path}: give a transforms.json file or a COLMAP model folder (sparse/0)")


def match_frames(pred: CameraSet, ref: CameraSet) -> tuple[CameraSet, CameraSet]:
    """Keep the frames both sets have, matched by file stem when the stems overlap, else by order."""
    def stems(cs: CameraSet) -> list[str]:
        return [Path(p).stem for p in cs.file_paths]

    ps, rs = stems(pred), stems(ref)
    shared = [s for s in ps if s in set(rs)]
    if len(shared) >= 2 and (len(shared) < len(ps) or len(shared) < len(rs) or ps != rs):
        pi = [ps.index(s) for s in shared]
        ri = [rs.index(s) for s in shared]
        return _take(pred, pi), _take(ref, ri)
    if len(pred) != len(ref):
        raise InputError(f"prediction has {len(pred)} frames and the reference {len(ref)}, with no matching file "
                         "names; give cameras of the same frames")
    return pred, ref


def _take(cs: CameraSet, idx: list[int]) -> CameraSet:
    return CameraSet(w2c=cs.w2c[idx], fx=cs.fx[idx], fy=cs.fy[idx], cx=cs.cx[idx], cy=cs.cy[idx], width=cs.width,
                     height=cs.height, file_paths=[cs.file_paths[i] for i in idx], times=cs.times[idx],
                     extra=cs.extra)
