"""Tests for sc4dgs_ns.model.deformation: encoding, architecture, initial state, fitting a known motion."""

from __future__ import annotations

import math

import pytest
import torch

from sc4dgs_ns.errors import InputError
from sc4dgs_ns.model.deformation import (
    DeformationConfig,
    DeformationField,
    deform_gaussians,
    encoding_dim,
    positional_encoding,
)


def test_positional_encoding_formula():
    x = torch.tensor([[0.3, -1.2], [2.0, 0.0]])
    enc = positional_encoding(x, num_freqs=3)
    assert enc.shape == (2, encoding_dim(2, 3)) == (2, 14)
    torch.testing.assert_close(enc[:, :2], x)
    for k in range(3):
        torch.testing.assert_close(enc[:, 2 + 4 * k: 4 + 4 * k], torch.sin(x * 2**k))
        torch.testing.assert_close(enc[:, 4 + 4 * k: 6 + 4 * k], torch.cos(x * 2**k))
    assert positional_encoding(x, 2, include_input=False).shape == (2, 8)
    assert enc[1, 2 + 4 * 2 + 0].item() == pytest.approx(math.sin(8.0), abs=1e-6)


def test_architecture_matches_deformable_3dgs():
    field = DeformationField()
    assert field.input_dim == 63 + 13
    assert len(field.layers) == 8 and all(layer.out_features == 256 for layer in field.layers)
    assert field.layers[0].in_features == 76
    assert field.layers[5].in_features == 256 + 76  # the layer after the skip at layer 4
    assert all(field.layers[i].in_features == 256 for i in (1, 2, 3, 4, 6, 7))


def test_shapes_time_forms_and_zero_initial_deformation():
    field = DeformationField(DeformationConfig(depth=4, width=32, skips=(1,)))
    means = torch.randn(10, 3)
    outs = [field(means, t) for t in (0.5, torch.tensor(0.5), torch.full((10,), 0.5), torch.full((10, 1), 0.5))]
    for d_means, d_quats, d_log_scales in outs:
        assert d_means.shape == (10, 3) and d_quats.shape == (10, 4) and d_log_scales.shape == (10, 3)
        assert d_means.dtype == torch.float32
        assert all(torch.all(o == 0) for o in (d_means, d_quats, d_log_scales))
    small = DeformationField(DeformationConfig(depth=4, width=32, skips=(1,), head_init_std=1e-4))
    assert 0 < max(o.abs().max().item() for o in small(means, 0.2)) < 1e-2


def test_deform_gaussians_conventions():
    means, quats, log_scales = torch.zeros(2, 3), torch.tensor([[2.0, 0, 0, 0], [0, 0, 3.0, 0]]), torch.zeros(2, 3)
    d = (torch.ones(2, 3), torch.full((2, 4), 0.1), torch.full((2, 3), math.log(2.0)))
    new_means, new_quats, new_log_scales = deform_gaussians(means, quats, log_scales, *d)
    torch.testing.assert_close(new_means, torch.ones(2, 3))
    torch.testing.assert_close(new_quats, torch.tensor([[1.1, 0.1, 0.1, 0.1], [0.1, 0.1, 1.1, 0.1]]))
    torch.testing.assert_close(new_log_scales.exp(), torch.full((2, 3), 2.0))


def test_chunked_forward_equals_whole_and_gradients_flow():
    torch.manual_seed(0)
    whole = DeformationField(DeformationConfig(depth=3, width=16, skips=(0,), head_init_std=0.1))
    chunked = DeformationField(DeformationConfig(depth=3, width=16, skips=(0,), head_init_std=0.1, chunk_size=7))
    chunked.load_state_dict(whole.state_dict())
    means = torch.randn(20, 3, requires_grad=True)
    times = torch.rand(20, 1)
    for a, b in zip(whole(means, times), chunked(means, times)):
        torch.testing.assert_close(a, b)
    sum(o.sum() for o in chunked(means, times)).backward()
    assert means.grad is not None and means.grad.abs().sum() > 0


def test_same_seed_same_field():
    config = DeformationConfig(depth=3, width=16, skips=(0,), head_init_std=0.1)
    means, times = torch.randn(5, 3), torch.rand(5, 1)
    torch.manual_seed(3)
    a = DeformationField(config)(means, times)
    torch.manual_seed(3)
    b = DeformationField(config)(means, times)
    torch.manual_seed(4)
    c = DeformationField(config)(means, times)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    assert not torch.equal(a[0], c[0])


def test_fits_a_known_motion():
    torch.manual_seed(0)
    field = DeformationField(DeformationConfig(depth=4, width=64, skips=(1,), position_freqs=4, time_freqs=4))
    means = torch.rand(64, 3) * 2 - 1
    times = torch.rand(64, 1)

    def target(m, t):  # rigid rotation about z growing with time, plus a rising log-scale
        angle = 0.8 * t[:, 0]
        x = m[:, 0] * torch.cos(angle) - m[:, 1] * torch.sin(angle)
        y = m[:, 0] * torch.sin(angle) + m[:, 1] * torch.cos(angle)
        return torch.stack([x, y, m[:, 2]], -1) - m, 0.5 * t.expand(-1, 3)

    d_means_true, d_log_scales_true = target(means, times)
    optim = torch.optim.Adam(field.parameters(), lr=3e-3)

    def error(m, t):
        d_means, _, d_log_scales = field(m, t)
        d_means_true, d_log_scales_true = target(m, t)
        return (d_means - d_means_true).square().mean() + (d_log_scales - d_log_scales_true).square().mean()

    initial = error(means, times).item()
    for _ in range(300):
        optim.zero_grad()
        loss = error(means, times)
        loss.backward()
        optim.step()
    held_out_means, held_out_times = torch.rand(32, 3) * 2 - 1, torch.rand(32, 1)
    assert error(means, times).item() < 0.02 * initial
    with torch.no_grad():
        assert error(held_out_means, held_out_times).item() < 0.2 * initial


def test_bad_config_and_inputs_raise():
    with pytest.raises(InputError, match="skips"):
        DeformationField(DeformationConfig(depth=4, skips=(3,)))
    field = DeformationField(DeformationConfig(depth=2, width=8, skips=()))
    with pytest.raises(ValueError, match="times"):
        field(torch.zeros(4, 3), torch.zeros(3))
    with pytest.raises(ValueError, match="means"):
        field(torch.zeros(4, 2), 0.0)


def test_log_scale_offsets_are_bounded():
    field = DeformationField(DeformationConfig(depth=2, width=8, skips=(), max_log_scale_offset=0.5))
    with torch.no_grad():
        field.head_log_scales.bias.fill_(100.0)
    _, _, d_log_scales = field(torch.zeros(4, 3), 0.5)
    assert torch.all(d_log_scales <= 0.5) and torch.all(d_log_scales > 0.49)
    unbounded = DeformationField(DeformationConfig(depth=2, width=8, skips=(), max_log_scale_offset=0.0))
    with torch.no_grad():
        unbounded.head_log_scales.bias.fill_(100.0)
    assert torch.allclose(unbounded(torch.zeros(4, 3), 0.5)[2], torch.full((4, 3), 100.0))
