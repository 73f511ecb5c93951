"""Sc4dgsModel on the CPU: offline construction, forward/backward, warm-up, time dependence, checkpoint round trip."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch

from nerfstudio.cameras.cameras import Cameras, CameraType
from nerfstudio.data.scene_box import SceneBox
from sc4dgs_ns.model.deformation import DeformationConfig
from sc4dgs_ns.ns.model import GAUSSIAN_KEYS, Sc4dgsModel, Sc4dgsModelConfig

WIDTH, HEIGHT = 32, 24


def _camera(time: float) -> Cameras:
    """One camera at z = +3 looking at the origin (OpenGL: looking along -z)."""
    c2w = torch.eye(4)[:3].clone()
    c2w[2, 3] = 3.0
    return Cameras(camera_to_worlds=c2w[None], fx=30.0, fy=30.0, cx=WIDTH / 2, cy=HEIGHT / 2, width=WIDTH,
                   height=HEIGHT, camera_type=CameraType.PERSPECTIVE, times=torch.tensor([[time]]))


def _model(seed: int = 0, num_points: int = 200, **overrides) -> Sc4dgsModel:
    generator = torch.Generator().manual_seed(seed)
    xyz = (torch.rand(num_points, 3, generator=generator) - 0.5) * 1.5  # [P, 3]
    rgb = torch.randint(0, 256, (num_points, 3), generator=generator, dtype=torch.uint8)
    config = Sc4dgsModelConfig(deformation=DeformationConfig(depth=3, width=32, skips=(0,)), sh_degree=1,
                               num_downscales=0, background_color="black", **overrides)
    torch.manual_seed(seed)
    return config.setup(scene_box=SceneBox(aabb=torch.tensor([[-1.0] * 3, [1.0] * 3])), num_train_data=4,
                        metadata={}, seed_points=(xyz, rgb))


def _train_step(model: Sc4dgsModel, step: int, time: float) -> dict:
    model.train()
    model.step_cb(SimpleNamespace(optimizers={}), step)
    outputs = model.get_outputs(_camera(time))
    target = torch.full((HEIGHT, WIDTH, 3), 0.5)
    loss = sum(model.get_loss_dict(outputs, {"image": target}).values())
    loss.backward()
    return outputs


def test_construction_is_offline_and_groups_the_mlp(no_network):
    model = _model()
    groups = model.get_param_groups()
    assert set(GAUSSIAN_KEYS) | {"deformation"} <= set(groups)
    mlp = list(model.deformation.parameters())
    assert mlp and {id(p) for p in groups["deformation"]} == {id(p) for p in mlp}
    assert all(p.device.type == "cpu" for p in model.parameters())
    # seed colours become the DC colour (SH degree > 0: RGB2SH, colours = SH * C0 + 0.5)
    assert torch.allclose(model.colors, model.seed_points[1].float() / 255, atol=1e-5)


def test_forward_backward_on_cpu_reaches_gaussians_and_mlp():
    model = _model(deformation_warmup_steps=0)
    outputs = _train_step(model, step=1, time=0.7)
    assert outputs["rgb"].shape == (HEIGHT, WIDTH, 3)
    assert torch.isfinite(outputs["rgb"]).all()
    assert model.means.grad is not None and model.means.grad.abs().sum() > 0
    mlp_grad = sum(p.grad.abs().sum() for p in model.deformation.parameters() if p.grad is not None)
    assert mlp_grad > 0
    assert model.info["means2d"].grad is not None  # what DefaultStrategy densifies on


def test_warmup_renders_the_static_canonical_scene():
    model = _model(deformation_warmup_steps=10)
    _train_step(model, step=3, time=0.9)
    assert not model.deformation_active()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in model.deformation.parameters())
    canonical = {k: model.gauss_params[k].detach() for k in GAUSSIAN_KEYS}
    deformed = model.deformed_gaussians(0.9)
    assert all(torch.equal(deformed[k], canonical[k]) for k in GAUSSIAN_KEYS)


def _perturb_mlp(model: Sc4dgsModel) -> None:
    generator = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for p in model.deformation.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=generator).to(p.device))


def test_rendering_follows_the_camera_time():
    model = _model(deformation_warmup_steps=0)
    _perturb_mlp(model)
    model.eval()
    at0, at1 = model.deformed_gaussians(0.0), model.deformed_gaussians(1.0)
    assert not torch.allclose(at0["means"], at1["means"])
    assert torch.equal(at0["opacities"], at1["opacities"])  # the deformation moves, turns and scales only
    with torch.no_grad():
        rgb0 = model.get_outputs_for_camera(_camera(0.0))["rgb"]
        rgb1 = model.get_outputs_for_camera(_camera(1.0))["rgb"]
    assert (rgb0 - rgb1).abs().max() > 1e-3


def test_static_model_ignores_time():
    model = _model(use_deformation=False, deformation_warmup_steps=0)
    _perturb_mlp(model)
    model.eval()
    with torch.no_grad():
        rgb0 = model.get_outputs_for_camera(_camera(0.0))["rgb"]
        rgb1 = model.get_outputs_for_camera(_camera(1.0))["rgb"]
    assert torch.equal(rgb0, rgb1)


def test_state_dict_round_trip_renders_identically():
    model = _model(seed=0, deformation_warmup_steps=5)
    _perturb_mlp(model)
    _train_step(model, step=7, time=0.4)
    model.eval()
    with torch.no_grad():
        expected = model.get_outputs_for_camera(_camera(0.4))["rgb"]
    state = {k: v.clone() for k, v in model.state_dict().items()}

    reloaded = _model(seed=3, num_points=57, deformation_warmup_steps=5)  # other size and weights
    reloaded.load_state_dict(state)
    reloaded.eval()
    assert reloaded.step == 7 and reloaded.deformation_active()
    with torch.no_grad():
        got = reloaded.get_outputs_for_camera(_camera(0.4))["rgb"]
    assert torch.allclose(got, expected, atol=1e-6, rtol=0)


def _as_splatfacto_on_cpu(monkeypatch) -> None:
    """Let splatfacto's own ``get_outputs`` run on the CPU: its gsplat call goes to the torch reference rasterizer
    and its ``.cuda()`` calls are no-ops."""
    import nerfstudio.models.splatfacto as splatfacto_module

    from sc4dgs_ns.model.rasterize import rasterize_gaussians

    def reference(*args, sparse_grad=False, **kwargs):
        return rasterize_gaussians(*args, backend="torch", **kwargs)

    monkeypatch.setattr(splatfacto_module, "rasterization", reference)
    monkeypatch.setattr(torch.Tensor, "cuda", lambda self, *a, **k: self)


@pytest.mark.parametrize("training", [True, False])
def test_without_deformation_outputs_equal_splatfacto(monkeypatch, training):
    from nerfstudio.models.splatfacto import SplatfactoModel

    _as_splatfacto_on_cpu(monkeypatch)
    model = _model(use_deformation=False, deformation_warmup_steps=0)
    model.train(training)
    model.step_cb(SimpleNamespace(optimizers={}), 250)  # SH degree 1 in use
    torch.manual_seed(0)
    ours = model.get_outputs(_camera(0.3))
    torch.manual_seed(0)
    theirs = SplatfactoModel.get_outputs(model, _camera(0.3))
    assert set(ours) == set(theirs)
    for key in ("rgb", "depth", "accumulation", "background"):
        if theirs[key] is None:
            assert ours[key] is None
        else:
            assert torch.allclose(ours[key], theirs[key], atol=1e-6), key


def test_crop_box_selects_on_deformed_means():
    from nerfstudio.data.scene_box import OrientedBox

    model = _model(deformation_warmup_steps=0)
    with torch.no_grad():  # every Gaussian moves by +10 in x at any time: outside the box canonically, inside deformed
        model.deformation.head_means.bias.copy_(torch.tensor([10.0, 0.0, 0.0]))
        model.gauss_params["means"].sub_(torch.tensor([10.0, 0.0, 0.0]))
    model.eval()
    box = OrientedBox(R=torch.eye(3), T=torch.zeros(3), S=torch.full((3,), 2.0))
    with torch.no_grad():
        cropped = model.get_outputs_for_camera(_camera(0.5), obb_box=box)
        uncropped = model.get_outputs_for_camera(_camera(0.5))
    assert cropped["accumulation"].max() > 0.1
    assert torch.allclose(cropped["rgb"], uncropped["rgb"], atol=1e-6)


@pytest.mark.cuda
@pytest.mark.parametrize("use_deformation", [False, True])
def test_cuda_forward_backward_at_480x270_and_splatfacto_parity(use_deformation):
    from nerfstudio.models.splatfacto import SplatfactoModel

    model = _model(num_points=20000, use_deformation=use_deformation, deformation_warmup_steps=0).cuda()
    _perturb_mlp(model)
    model.train()
    model.step_cb(SimpleNamespace(optimizers={}), 1)
    c2w = torch.eye(4)[:3].clone()
    c2w[2, 3] = 3.0
    camera = Cameras(camera_to_worlds=c2w[None], fx=400.0, fy=400.0, cx=240.0, cy=135.0, width=480, height=270,
                     camera_type=CameraType.PERSPECTIVE, times=torch.tensor([[0.3]])).to("cuda")
    outputs = model.get_outputs(camera)
    assert outputs["rgb"].shape == (270, 480, 3) and outputs["rgb"].is_cuda
    loss = sum(model.get_loss_dict(outputs, {"image": torch.full((270, 480, 3), 0.5, device="cuda")}).values())
    loss.backward()
    assert torch.isfinite(model.means.grad).all() and model.means.grad.abs().sum() > 0
    if use_deformation:
        assert sum(p.grad.abs().sum() for p in model.deformation.parameters()) > 0
    else:
        model.eval()
        with torch.no_grad():
            ours = model.get_outputs(camera)
            theirs = SplatfactoModel.get_outputs(model, camera)
        assert torch.allclose(ours["rgb"], theirs["rgb"], atol=1e-6)
        assert torch.allclose(ours["depth"], theirs["depth"], atol=1e-5)


@pytest.mark.parametrize("guard", [True, False])
def test_one_nonfinite_gradient_cannot_poison_the_shared_mlp(guard):
    model = _model(deformation_warmup_steps=0, guard_nonfinite_gradients=guard)
    _perturb_mlp(model)
    model.train()
    gaussians = model._deformed(0.5)
    loss = gaussians["means"].sum() + gaussians["scales"].sum()
    gaussians["means"].register_hook(lambda g: torch.where(torch.arange(len(g))[:, None] == 3, torch.nan, g))
    loss.backward()
    grads = torch.cat([p.grad.reshape(-1) for p in model.deformation.parameters() if p.grad is not None])
    assert torch.isfinite(grads).all() == guard
    if guard:
        assert grads.abs().sum() > 0  # the other Gaussians still train the MLP


def test_loss_holds_the_deformation_l2_in_training_only():
    model = _model(deformation_warmup_steps=0)
    _perturb_mlp(model)
    outputs = _train_step(model, step=1, time=0.5)
    losses = model.get_loss_dict(outputs, {"image": torch.full((HEIGHT, WIDTH, 3), 0.5)})
    d_means, d_quats, d_scales = model._last_offsets
    expected = 0.01 * sum((d ** 2).sum(-1).mean() for d in (d_means, d_quats, d_scales))
    assert torch.allclose(losses["deformation_l2"], expected) and expected > 0
    model.eval()
    with torch.no_grad():
        outputs = model.get_outputs(_camera(0.5))
    assert "deformation_l2" not in model.get_loss_dict(outputs, {"image": torch.full((HEIGHT, WIDTH, 3), 0.5)})


def test_a_nonfinite_gaussian_cannot_poison_the_shared_mlp():
    model = _model(deformation_warmup_steps=0)
    _perturb_mlp(model)
    with torch.no_grad():
        model.gauss_params["means"][5] = torch.nan
    model.train()
    gaussians = model._deformed(0.5)
    finite = torch.isfinite(gaussians["means"]).all(-1)
    (gaussians["means"][finite].sum() + gaussians["scales"][finite].sum()).backward()
    grads = torch.cat([p.grad.reshape(-1) for p in model.deformation.parameters() if p.grad is not None])
    assert torch.isfinite(grads).all() and grads.abs().sum() > 0


def test_eval_metrics_on_the_static_part_when_the_frame_has_a_motion_mask():
    model = _model(deformation_warmup_steps=0)
    model.eval()
    gt = torch.full((96, 128, 3), 0.5)  # large enough for LPIPS' AlexNet
    moving = torch.zeros(96, 128, 1, dtype=torch.bool)
    moving[10:60, 20:70] = True
    pred = gt + torch.where(moving, 0.3, 0.02)  # [H, W, 3]
    outputs = {"rgb": pred, "background": torch.zeros(3)}
    metrics, _ = model.get_image_metrics_and_images(outputs, {"image": gt, "motion_mask": moving})
    assert metrics["psnr_static"] == pytest.approx(-10 * math.log10(0.02 ** 2), abs=1e-3)
    share = float(moving.float().mean())
    assert metrics["psnr"] == pytest.approx(-10 * math.log10(share * 0.09 + (1 - share) * 0.0004), abs=1e-3)
    assert metrics["ssim_static"] > metrics["ssim"]
    plain, _ = model.get_image_metrics_and_images(outputs, {"image": gt})
    assert "psnr_static" not in plain and plain["psnr"] == pytest.approx(metrics["psnr"])
    model.eval_metrics_record = []  # as the pipeline sets it while averaging: a frame its mask covers entirely
    everywhere, _ = model.get_image_metrics_and_images(outputs, {"image": gt, "motion_mask": torch.ones_like(moving)})
    assert math.isnan(everywhere["psnr_static"]) and math.isnan(model.eval_metrics_record[0]["ssim_static"])


def test_deformation_l2_weighted_down_for_gaussians_drawn_inside_the_motion_mask():
    from sc4dgs_ns.geometry import opengl_c2w_to_opencv_w2c, project_points

    model = _model(deformation_warmup_steps=0, moving_deformation_l2_factor=0.1)
    _perturb_mlp(model)
    target = torch.full((HEIGHT, WIDTH, 3), 0.5)
    left = torch.zeros(HEIGHT, WIDTH, 1, dtype=torch.bool)
    left[:, : WIDTH // 2] = True

    def l2(mask):
        outputs = _train_step(model, step=1, time=0.5)
        batch = {"image": target} if mask is None else {"image": target, "motion_mask": mask}
        return float(model.get_loss_dict(outputs, batch)["deformation_l2"].detach())

    unmasked = l2(None)
    assert l2(torch.zeros_like(left)) == pytest.approx(unmasked, rel=1e-6)
    assert l2(torch.ones_like(left)) == pytest.approx(0.1 * unmasked, rel=1e-5)  # every Gaussian is in view
    half = l2(left)
    offsets = sum((o.detach() ** 2).sum(-1) for o in model._last_offsets)  # [N]
    c2w = torch.cat([_camera(0.5).camera_to_worlds[0], torch.tensor([[0.0, 0.0, 0.0, 1.0]])])
    uv, _ = project_points(model.deformed_gaussians(0.5)["means"], opengl_c2w_to_opencv_w2c(c2w),
                           _camera(0.5).get_intrinsics_matrices()[0])
    on_left = uv[:, 0] < WIDTH / 2  # the deformed centres drawn in the masked half
    assert 0 < on_left.float().mean() < 1
    expected = 0.01 * (torch.where(on_left, 0.1, 1.0) * offsets).mean()
    assert half == pytest.approx(float(expected), rel=1e-5)
    static_model = _model(deformation_warmup_steps=0)  # factor 1: the mask changes nothing
    _perturb_mlp(static_model)
    outputs = _train_step(static_model, step=1, time=0.5)
    plain = static_model.get_loss_dict(outputs, {"image": target})["deformation_l2"]
    assert torch.equal(static_model.get_loss_dict(outputs, {"image": target, "motion_mask": left})["deformation_l2"],
                       plain)


def test_bad_moving_deformation_l2_factor_is_named():
    from sc4dgs_ns.errors import InputError

    with pytest.raises(InputError, match="--pipeline.model.moving-deformation-l2-factor -1"):
        _model(moving_deformation_l2_factor=-1.0)
