"""Device placement on a simulated CUDA device (torch's FakeTensorMode: shapes and devices without a GPU;
its autograd needs a real device, so these are forward passes; the CUDA tests run backward on a GPU).

A tensor constant built without ``device=`` lands on the CPU and breaks the first CUDA step ("Expected all tensors
to be on the same device"); these tests run the tensor functions of the training path on fake CUDA tensors, where
such a mix raises here too, and check the device-bound modules for constants built without a device.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
import torch
from torch._subclasses.fake_tensor import FakeTensorMode

from sc4dgs_ns import geometry
from sc4dgs_ns.model.deformation import DeformationConfig, DeformationField, deform_gaussians

PACKAGE = Path(__file__).resolve().parents[1] / "sc4dgs_ns"
DEVICE_BOUND_MODULES = ["geometry.py", "model/deformation.py", "model/rasterize.py", "ns/model.py"]
"""Modules whose tensor code runs on the training device."""
CONSTRUCTORS = {"tensor", "as_tensor", "zeros", "ones", "full", "empty", "eye", "arange", "linspace", "rand",
                "randn", "randint"}


@pytest.fixture
def fake_cuda():
    with FakeTensorMode(allow_non_fake_inputs=True):
        yield torch.device("cuda")


def test_fake_cuda_catches_a_cpu_constant(fake_cuda):
    with pytest.raises(Exception, match="same device|devices"):
        torch.zeros(2, 4, 4, device=fake_cuda) @ torch.eye(4)


def test_camera_conversions_stay_on_the_device(fake_cuda):
    c2w = torch.zeros(3, 4, 4, device=fake_cuda)
    assert geometry.opengl_c2w_to_opencv_w2c(c2w).device.type == "cuda"
    assert geometry.opencv_w2c_to_opengl_c2w(c2w).device.type == "cuda"
    assert geometry.invert_rigid(c2w).device.type == "cuda"
    quats = torch.zeros(5, 4, device=fake_cuda)
    assert geometry.quat_to_rotmat(quats).device.type == "cuda"
    points = torch.zeros(3, 7, 3, device=fake_cuda)
    K = torch.zeros(3, 3, 3, device=fake_cuda)
    uv, depth = geometry.project_points(points, c2w, K)
    assert uv.device.type == depth.device.type == "cuda"
    assert geometry.unproject_pixels(uv, depth, c2w, K).device.type == "cuda"


@pytest.mark.parametrize("times", ["float", "scalar", "column"])
def test_deformation_stays_on_the_device(fake_cuda, times):
    with fake_cuda:  # parameters built on the (fake) device
        field = DeformationField(DeformationConfig(depth=3, width=16, skips=(0,)))
    means = torch.zeros(11, 3, device=fake_cuda)
    t = {"float": 0.5, "scalar": torch.tensor(0.5, device=fake_cuda),
         "column": torch.zeros(11, 1, device=fake_cuda)}[times]
    d_means, d_quats, d_scales = field(means, t)
    moved = deform_gaussians(means, torch.ones(11, 4, device=fake_cuda), torch.zeros(11, 3, device=fake_cuda),
                             d_means, d_quats, d_scales)
    assert all(x.device.type == "cuda" for x in moved)


def _constructors_without_device(path: Path) -> list[str]:
    """``torch.<constructor>(...)`` calls in ``path`` without a ``device=`` keyword, as 'file:line'."""
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in CONSTRUCTORS
                and isinstance(node.func.value, ast.Name) and node.func.value.id == "torch"
                and not any(k.arg == "device" for k in node.keywords)):
            found.append(f"{path.relative_to(PACKAGE)}:{node.lineno}")
    return found


def test_device_bound_modules_build_constants_on_a_device():
    offenders = [hit for module in DEVICE_BOUND_MODULES for hit in _constructors_without_device(PACKAGE / module)]
    assert offenders == [], f"torch constructors without device= (use device=..., *_like or x.new_*): {offenders}"


@pytest.mark.cuda
def test_on_a_real_gpu_forward_and_backward_stay_on_the_device():
    device = torch.device("cuda")
    c2w = torch.eye(4, device=device).repeat(3, 1, 1)
    assert geometry.opengl_c2w_to_opencv_w2c(c2w).device.type == "cuda"
    assert geometry.opencv_w2c_to_opengl_c2w(c2w).device.type == "cuda"
    field = DeformationField(DeformationConfig(depth=3, width=16, skips=(0,), head_init_std=0.01)).to(device)
    means = torch.randn(11, 3, device=device, requires_grad=True)
    moved = deform_gaussians(means, torch.ones(11, 4, device=device), torch.zeros(11, 3, device=device),
                             *field(means, 0.5))
    sum(x.sum() for x in moved).backward()
    assert means.grad is not None and all(p.grad is not None for p in field.parameters())
