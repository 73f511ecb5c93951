"""The SC-4DGS nerfstudio model: splatfacto's canonical Gaussians plus a deformation MLP applied at each camera time.

Everything else (densification with gsplat's ``DefaultStrategy``, the (1 - λ) L1 + λ (1 - SSIM) loss, metrics) is
splatfacto's. The overrides are the deformation, rendering through :func:`sc4dgs_ns.model.rasterize.rasterize_gaussians`
(gsplat on CUDA, a torch reference on the CPU, so the whole model runs without a GPU), the offline LPIPS metric and,
for frames with a motion mask (:mod:`sc4dgs_ns.ns.datamanager`), PSNR and SSIM over their static part
(``psnr_static``, ``ssim_static``). The masks never enter the loss: the moving object is reconstructed as the rest.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Dict, Iterator, List, Literal, Tuple, Type, Union

import torch
from torch.nn import Parameter

from nerfstudio.cameras.cameras import Cameras
from nerfstudio.models.splatfacto import RGB2SH, SplatfactoModel, SplatfactoModelConfig
from sc4dgs_ns.compat import install_hooks
from sc4dgs_ns.errors import InputError
from sc4dgs_ns.geometry import opengl_c2w_to_opencv_w2c, project_points
from sc4dgs_ns.model.deformation import DeformationConfig, DeformationField, deform_gaussians

GAUSSIAN_KEYS = ("means", "scales", "quats", "features_dc", "features_rest", "opacities")
"""Per-Gaussian parameters, as splatfacto stores them (log scales, logit opacities, SH coefficients)."""


@dataclass
class Sc4dgsModelConfig(SplatfactoModelConfig):
    """SC-4DGS: splatfacto Gaussians in a canonical space, moved to each frame's time by a deformation MLP."""

    _target: Type = field(default_factory=lambda: Sc4dgsModel)
    deformation: DeformationConfig = field(default_factory=DeformationConfig)
    """The deformation MLP (time-conditioned offsets of means, rotations and log scales)."""
    use_deformation: bool = True
    """Apply the deformation field; off gives a static splatfacto scene (a baseline for the same data)."""
    deformation_warmup_steps: int = 1000
    """Train the canonical Gaussians alone (static) for this many steps before the deformation is switched on
    (Deformable-3DGS uses 3000 for 40k-step runs; short clips need fewer)."""
    rasterizer_backend: Literal["auto", "gsplat", "torch"] = "auto"
    """Rasterizer: gsplat's CUDA kernels, the pure-torch reference (CPU), or auto (gsplat on CUDA tensors)."""
    deformation_l2_weight: float = 0.01
    """Weight of the deformation offsets in the loss: the squared norms of the position (scene units), quaternion and
    log-scale offsets of each Gaussian, summed, averaged over the Gaussians. It asks for the smallest
    deformation that explains the frames. Without it, offsets that leave the images unchanged (a Gaussian sliding
    along its camera ray, which a rotating camera cannot see) drift without bound and the run diverges."""
    moving_deformation_l2_factor: float = 1.0
    """Scale of ``deformation_l2`` for the Gaussians drawn inside the training frame's motion mask (their deformed
    centre projects into it): below 1 lets the moving object's Gaussians move more freely than the static scene's,
    which the full weight keeps still. 1 treats every Gaussian alike; frames without a mask are not affected."""
    guard_nonfinite_gradients: bool = True
    """Zero non-finite gradients where they enter the deformation MLP: the MLP is shared by every Gaussian, so one
    NaN from a degenerate Gaussian in the rasterizer's backward would otherwise poison all of them in one step."""


@contextmanager
def _offline_lpips() -> Iterator[None]:
    """Make splatfacto's ``populate_modules`` build the offline LPIPS instead of torchmetrics' (which downloads)."""
    import torchmetrics.image.lpip as lpip_module

    from sc4dgs_ns.eval.lpips import offline_lpips_metric

    original = lpip_module.LearnedPerceptualImagePatchSimilarity
    lpip_module.LearnedPerceptualImagePatchSimilarity = lambda **_: offline_lpips_metric()
    try:
        yield
    finally:
        lpip_module.LearnedPerceptualImagePatchSimilarity = original


def _finite_gradient(grad: torch.Tensor) -> torch.Tensor:
    """``grad`` with NaN and infinite entries set to 0."""
    return torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0)


class Sc4dgsModel(SplatfactoModel):
    """Canonical Gaussians + :class:`~sc4dgs_ns.model.deformation.DeformationField`, rendered per camera time."""

    config: Sc4dgsModelConfig

    def populate_modules(self) -> None:
        install_hooks()  # one-line errors, checkpoint globals, ffmpeg for ns-render (as the DataParser does)
        seed_points = self.seed_points
        if seed_points is not None:
            # splatfacto builds seed colours directly on CUDA; hide them and set the colours here instead.
            self.seed_points = (seed_points[0], seed_points[1][:0])
        with _offline_lpips():
            super().populate_modules()
        self.seed_points = seed_points
        if seed_points is not None and not self.config.random_init and len(seed_points[1]) > 0:
            rgb = seed_points[1].float() / 255.0  # [N, 3]
            dc = RGB2SH(rgb) if self.config.sh_degree > 0 else torch.logit(rgb, eps=1e-10)
            self.gauss_params["features_dc"] = Parameter(dc.to(self.means.device))

        factor = self.config.moving_deformation_l2_factor
        if not (isinstance(factor, (int, float)) and 0 <= factor < float("inf")):
            raise InputError(f"--pipeline.model.moving-deformation-l2-factor {factor!r}: must be a number >= 0 "
                             "(1: the moving Gaussians as the others)")
        self.deformation = DeformationField(self.config.deformation)
        self._last_offsets = None  # the deformation offsets of the last training forward
        self._last_pixels = None  # where that forward drew each Gaussian: (uv [N, 2], depth [N], height, width)
        # Set to a list by the pipeline while it averages held-out metrics: each frame's static-part metrics.
        self.eval_metrics_record: Union[List[Dict[str, float]], None] = None
        # The training step, saved with the checkpoint so that a reloaded model renders as it did when saved
        # (splatfacto assumes a fully trained model, step 30000, on load).
        self.register_buffer("trained_steps", torch.zeros((), dtype=torch.long, device=self.means.device))

    def load_state_dict(self, dict, **kwargs):  # type: ignore
        result = super().load_state_dict(dict, **kwargs)
        self.step = int(self.trained_steps.item())
        return result

    def step_cb(self, optimizers, step):
        super().step_cb(optimizers, step)
        self.trained_steps.fill_(step)

    def get_param_groups(self) -> Dict[str, List[Parameter]]:
        groups = super().get_param_groups()
        groups["deformation"] = list(self.deformation.parameters())
        return groups

    def deformation_active(self) -> bool:
        """Whether the deformation is applied now (on, and past the static warm-up)."""
        return self.config.use_deformation and self.step >= self.config.deformation_warmup_steps

    def _deformed(self, time: float) -> Dict[str, torch.Tensor]:
        self._last_offsets = None
        params = {name: self.gauss_params[name] for name in GAUSSIAN_KEYS}
        if not self.deformation_active():
            return params
        means = params["means"]  # [N, 3]
        times = means.new_full((means.shape[0], 1), float(time))  # [N, 1]
        # As Deformable-3DGS, the MLP reads the canonical positions without moving them through its input.
        mlp_input = means.detach()
        if self.config.guard_nonfinite_gradients:  # a non-finite Gaussian must not reach the shared weights either
            mlp_input = torch.nan_to_num(mlp_input, nan=0.0, posinf=0.0, neginf=0.0)
        offsets = self.deformation(mlp_input, times)
        if self.training and torch.is_grad_enabled():
            self._last_offsets = offsets  # for the deformation_l2 loss of this step
        if self.config.guard_nonfinite_gradients and torch.is_grad_enabled():
            for offset in offsets:
                if offset.requires_grad:
                    offset.register_hook(_finite_gradient)
        means, quats, log_scales = deform_gaussians(means, params["quats"], params["scales"], *offsets)
        return {**params, "means": means, "quats": quats, "scales": log_scales}

    def get_loss_dict(self, outputs, batch, metrics_dict=None) -> Dict[str, torch.Tensor]:
        """splatfacto's losses plus ``deformation_l2`` (see ``deformation_l2_weight``) in training."""
        with torch.profiler.record_function("sc4dgs.loss"):
            loss_dict = super().get_loss_dict(outputs, batch, metrics_dict)
        offsets = getattr(self, "_last_offsets", None)
        if self.training and offsets is not None and self.config.deformation_l2_weight > 0:
            per_gaussian = sum((offset.float() ** 2).sum(-1) for offset in offsets)  # [N]
            weights = self._moving_weights(batch)
            if weights is not None:
                per_gaussian = per_gaussian * weights
            loss_dict["deformation_l2"] = self.config.deformation_l2_weight * per_gaussian.mean()
        return loss_dict

    def _moving_weights(self, batch: Dict[str, torch.Tensor]) -> Union[torch.Tensor, None]:
        """``moving_deformation_l2_factor`` for the Gaussians the last training forward drew inside the batch's
        motion mask, 1 for the others ``[N]``; None when it does not apply (factor 1, no mask)."""
        from sc4dgs_ns.ns.datamanager import MOTION_MASK

        pixels = getattr(self, "_last_pixels", None)
        if pixels is None or MOTION_MASK not in batch:
            return None
        uv, depth, height, width = pixels
        moving = batch[MOTION_MASK].to(uv.device)[..., 0]  # [h, w] bool, possibly at another resolution
        column = torch.floor(uv[:, 0] * moving.shape[1] / width).long()  # [N] (pixel centres at +0.5)
        row = torch.floor(uv[:, 1] * moving.shape[0] / height).long()
        inside = (depth > 0) & (column >= 0) & (column < moving.shape[1]) & (row >= 0) & (row < moving.shape[0])
        drawn_moving = torch.zeros_like(inside)
        drawn_moving[inside] = moving[row[inside], column[inside]]
        factor = self.config.moving_deformation_l2_factor
        return torch.where(drawn_moving, torch.full_like(uv[:, 0], factor), torch.ones_like(uv[:, 0]))

    def get_image_metrics_and_images(self, outputs: Dict[str, torch.Tensor], batch: Dict[str, torch.Tensor]
                                     ) -> Tuple[Dict[str, float], Dict[str, torch.Tensor]]:
        """splatfacto's metrics (PSNR, SSIM, LPIPS on the whole frame) and images, plus ``psnr_static`` and
        ``ssim_static`` over the pixels outside the frame's motion mask when it has one."""
        from sc4dgs_ns.eval.masked import masked_psnr, masked_ssim
        from sc4dgs_ns.ns.datamanager import MOTION_MASK

        metrics, images = super().get_image_metrics_and_images(outputs, batch)
        if MOTION_MASK not in batch:
            return metrics, images
        gt = self.composite_with_background(self.get_gt_img(batch["image"]), outputs["background"])  # [H, W, 3]
        moving = batch[MOTION_MASK].to(self.device)[..., 0]  # [h, w] bool
        if moving.shape != gt.shape[:2]:  # the image was downscaled for a training-time evaluation
            moving = torch.nn.functional.interpolate(moving[None, None].float(), size=gt.shape[:2])[0, 0] > 0
        gt = torch.moveaxis(gt, -1, 0)[None]  # [1, 3, H, W]
        pred = torch.moveaxis(outputs["rgb"], -1, 0)[None]  # [1, 3, H, W]
        metrics["psnr_static"] = masked_psnr(pred, gt, ~moving)
        metrics["ssim_static"] = masked_ssim(pred, gt, ~moving, self.ssim.win)
        if self.eval_metrics_record is not None:
            self.eval_metrics_record.append({key: metrics[key] for key in ("psnr_static", "ssim_static")})
        return metrics, images

    @torch.no_grad()
    def deformed_gaussians(self, time: float) -> Dict[str, torch.Tensor]:
        """All Gaussians at ``time`` in [0, 1], in splatfacto's parameter form (``means`` [N, 3], ``quats`` [N, 4]
        wxyz unnormalised, ``scales`` [N, 3] log, ``opacities`` [N, 1] logit, ``features_dc`` [N, 3],
        ``features_rest`` [N, K, 3]): what the renderer draws for a camera at that time."""
        return {name: value.detach().clone() for name, value in self._deformed(time).items()}

    def get_outputs(self, camera: Cameras) -> Dict[str, Union[torch.Tensor, List]]:
        """Render one camera at its time (``camera.times``; 0 when it has none).

        splatfacto's ``get_outputs`` step by step, with two differences: the Gaussians are deformed to the camera's
        time first (so the crop box and everything after it see the deformed scene), and rendering goes through
        :func:`~sc4dgs_ns.model.rasterize.rasterize_gaussians` (splatfacto calls gsplat and ``.cuda()`` directly,
        which cannot run on the CPU). ``tests/ns/test_model.py`` checks that with the deformation off the outputs
        equal splatfacto's."""
        from sc4dgs_ns.model.rasterize import rasterize_gaussians

        if self.training:
            assert camera.shape[0] == 1, "Only one camera at a time"
            c2w = self.camera_optimizer.apply_to_camera(camera)  # [1, 3, 4] OpenGL
        else:
            c2w = camera.camera_to_worlds
        time = float(camera.times.reshape(-1)[0]) if camera.times is not None else 0.0

        with torch.profiler.record_function("sc4dgs.deformation"):
            gaussians = self._deformed(time)
        if self.crop_box is not None and not self.training:
            keep = self.crop_box.within(gaussians["means"]).squeeze()
            if keep.sum() == 0:
                return self.get_empty_outputs(int(camera.width.item()), int(camera.height.item()),
                                              self.background_color)
            gaussians = {name: value[keep] for name, value in gaussians.items()}

        scale_factor = self._get_downscale_factor()
        camera.rescale_output_resolution(1 / scale_factor)
        K = camera.get_intrinsics_matrices().to(self.device)  # [1, 3, 3]
        W, H = int(camera.width.item()), int(camera.height.item())
        self.last_size = (H, W)
        camera.rescale_output_resolution(scale_factor)

        bottom = c2w.new_tensor([0.0, 0.0, 0.0, 1.0]).expand(c2w.shape[0], 1, 4)
        viewmats = opengl_c2w_to_opencv_w2c(torch.cat([c2w[:, :3, :4], bottom], dim=1))  # [1, 4, 4]
        self._last_pixels = None
        if self._last_offsets is not None and self.config.moving_deformation_l2_factor != 1.0:
            uv, depth = project_points(gaussians["means"].detach(), viewmats[0].detach(), K[0])  # [N, 2], [N]
            self._last_pixels = (uv, depth, H, W)
        render_mode = "RGB+ED" if self.config.output_depth_during_training or not self.training else "RGB"
        colors = torch.cat((gaussians["features_dc"][:, None, :], gaussians["features_rest"]), dim=1)
        if self.config.sh_degree > 0:
            sh_degree = min(self.step // self.config.sh_degree_interval, self.config.sh_degree)
        else:
            colors, sh_degree = torch.sigmoid(colors[:, 0, :]), None

        with torch.profiler.record_function("sc4dgs.rasterize"):
            render, alpha, self.info = rasterize_gaussians(
                means=gaussians["means"],
                quats=gaussians["quats"],
                scales=torch.exp(gaussians["scales"]),
                opacities=torch.sigmoid(gaussians["opacities"]).squeeze(-1),
                colors=colors,
                viewmats=viewmats,
                Ks=K,
                width=W,
                height=H,
                near_plane=0.01,
                far_plane=1e10,
                sh_degree=sh_degree,
                render_mode=render_mode,
                packed=False,
                absgrad=self.strategy.absgrad,
                rasterize_mode=self.config.rasterize_mode,
                backend=self.config.rasterizer_backend,
            )
        if self.training:
            self.strategy.step_pre_backward(self.gauss_params, self.optimizers, self.strategy_state, self.step,
                                            self.info)

        background = self._get_background_color()
        rgb = torch.clamp(render[..., :3] + (1 - alpha) * background, 0.0, 1.0)
        if self.config.use_bilateral_grid and self.training and camera.metadata and "cam_idx" in camera.metadata:
            rgb = self._apply_bilateral_grid(rgb, camera.metadata["cam_idx"], H, W)
        depth = None
        if render_mode == "RGB+ED":
            depth = torch.where(alpha > 0, render[..., 3:4], render[..., 3:4].detach().max()).squeeze(0)
        if background.shape[0] == 3 and not self.training:
            background = background.expand(H, W, 3)
        return {"rgb": rgb.squeeze(0), "depth": depth, "accumulation": alpha.squeeze(0), "background": background}
