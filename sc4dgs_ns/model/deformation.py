"""Deformation field of Deformable-3DGS: an MLP mapping (canonical position, time) to per-Gaussian offsets.

Architecture (Yang et al. 2023, ``DeformNetwork``): NeRF positional encodings of the canonical position and of the
time are concatenated and fed to ``depth`` ReLU layers of ``width`` units; after each layer listed in ``skips`` the
encoded input is concatenated again (the default ``(4,)`` makes the 6th layer see ``width + input`` features). Three
linear heads give the position offset, a quaternion offset and a log-scale offset.

How the offsets are applied (:func:`deform_gaussians`):

* position: ``means + d_means``;
* rotation: ``normalize(quats) + d_quats``, i.e. the delta is *added* to the unit canonical quaternion (w, x, y, z)
  and the sum is left for the rasterizer to normalise, as Deformable-3DGS does;
* scale: ``log_scales + d_log_scales``, i.e. added in log space (Deformable-3DGS adds to the activated scale; adding in
  log space keeps scales positive). The MLP's log-scale output passes through ``b * tanh(x / b)`` with
  ``b = max_log_scale_offset``, so a Gaussian grows or shrinks over time by at most a factor ``e^b``: unbounded, an
  offset of 30 (seen on a GPU run of a real clip) makes a Gaussian cover the whole view and the run diverges.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sc4dgs_ns.errors import InputError


def positional_encoding(x: Tensor, num_freqs: int, include_input: bool = True) -> Tensor:
    """NeRF positional encoding ``[..., D] -> [..., D * (include_input + 2 * num_freqs)]``.

    Output order: ``x, sin(2^0 x), cos(2^0 x), sin(2^1 x), cos(2^1 x), ..., cos(2^(L-1) x)`` (each term ``[..., D]``),
    the frequencies ``2^k`` without a factor pi, as NeRF's and Deformable-3DGS's code.
    """
    parts = [x] if include_input else []
    for k in range(num_freqs):
        scaled = x * (2.0**k)
        parts += [torch.sin(scaled), torch.cos(scaled)]
    return torch.cat(parts, dim=-1)


def encoding_dim(input_dim: int, num_freqs: int, include_input: bool = True) -> int:
    """Width of :func:`positional_encoding`'s output for ``input_dim`` inputs."""
    return input_dim * (int(include_input) + 2 * num_freqs)


@dataclass
class DeformationConfig:
    """Deformable-3DGS deformation MLP."""

    depth: int = 8
    """Number of hidden ReLU layers."""
    width: int = 256
    """Units per hidden layer."""
    skips: tuple[int, ...] = (4,)
    """Hidden layers (0-based) after which the encoded input is concatenated again."""
    position_freqs: int = 10
    """Frequencies of the positional encoding of the canonical position."""
    time_freqs: int = 6
    """Frequencies of the positional encoding of the time (times are in [0, 1])."""
    mixed_precision: bool = False
    """Run the MLP under bf16 autocast on CUDA (the encodings and outputs stay float32); ignored on CPU."""
    head_init_std: float = 0.0
    """Standard deviation of the output heads' initial weights (biases start at 0); 0 makes the initial deformation
    exactly zero."""
    chunk_size: int = 0
    """Evaluate at most this many points per MLP call (bounds memory when deforming many points); 0 = all at once."""
    max_log_scale_offset: float = 1.0
    """Bound b of the log-scale offset (``b * tanh(x / b)``): scales change over time by at most a factor e^b;
    0 leaves it unbounded."""
    compile: bool = False
    """Compile the encodings and the MLP with ``torch.compile`` on CUDA (dynamic shapes; the first steps spend a minute
    compiling); ignored on CPU."""


class DeformationField(nn.Module):
    """``(canonical means [N, 3], times) -> (d_means [N, 3], d_quats [N, 4], d_log_scales [N, 3])``."""

    def __init__(self, config: DeformationConfig | None = None) -> None:
        super().__init__()
        self.config = config = config or DeformationConfig()
        self._compiled_mlp = None  # torch.compile of the encoding + MLP, made on the first CUDA call when config.compile
        if config.depth < 1 or config.width < 1:
            raise InputError(f"DeformationConfig: depth={config.depth}, width={config.width}; both must be >= 1")
        if any(s < 0 or s >= config.depth - 1 for s in config.skips):
            raise InputError(f"DeformationConfig.skips={config.skips}: each must be in [0, depth - 2] "
                             f"(= [0, {config.depth - 2}])")
        if config.position_freqs < 0 or config.time_freqs < 0 or config.chunk_size < 0:
            raise InputError("DeformationConfig: position_freqs, time_freqs and chunk_size must be >= 0")
        if not config.max_log_scale_offset >= 0:
            raise InputError(f"DeformationConfig.max_log_scale_offset={config.max_log_scale_offset}: must be >= 0 "
                             "(0 leaves the log-scale offsets unbounded)")
        self.input_dim = encoding_dim(3, config.position_freqs) + encoding_dim(1, config.time_freqs)
        layers = [nn.Linear(self.input_dim, config.width)]
        for i in range(config.depth - 1):
            extra = self.input_dim if i in config.skips else 0
            layers.append(nn.Linear(config.width + extra, config.width))
        self.layers = nn.ModuleList(layers)
        self.head_means = nn.Linear(config.width, 3)
        self.head_quats = nn.Linear(config.width, 4)
        self.head_log_scales = nn.Linear(config.width, 3)
        for head in (self.head_means, self.head_quats, self.head_log_scales):
            if config.head_init_std > 0:
                nn.init.normal_(head.weight, std=config.head_init_std)
            else:
                nn.init.zeros_(head.weight)
            nn.init.zeros_(head.bias)

    def encode(self, means: Tensor, times: Tensor) -> Tensor:
        """Encoded MLP input ``[N, input_dim]`` from means [N, 3] and times [N, 1]."""
        return torch.cat([positional_encoding(means, self.config.position_freqs),
                          positional_encoding(times, self.config.time_freqs)], dim=-1)

    def _mlp(self, encoded: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        h = encoded
        for i, layer in enumerate(self.layers):
            h = F.relu(layer(h))
            if i in self.config.skips:
                h = torch.cat([encoded.to(h.dtype), h], dim=-1)
        d_log_scales = self.head_log_scales(h)
        bound = self.config.max_log_scale_offset
        if bound > 0:
            d_log_scales = bound * torch.tanh(d_log_scales / bound)
        return self.head_means(h), self.head_quats(h), d_log_scales

    def _encode_and_mlp(self, means: Tensor, times: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        return self._mlp(self.encode(means, times))

    def forward(self, means: Tensor, times: Tensor | float) -> tuple[Tensor, Tensor, Tensor]:
        """Offsets for canonical ``means`` [N, 3] at ``times`` ([N, 1], [N], a scalar tensor or a float in [0, 1]).

        Returns float32 (or the means' dtype) ``d_means`` [N, 3], ``d_quats`` [N, 4], ``d_log_scales`` [N, 3].
        """
        if means.dim() != 2 or means.shape[1] != 3:
            raise ValueError(f"DeformationField: means has shape {tuple(means.shape)}, expected [N, 3]")
        times = torch.as_tensor(times, dtype=means.dtype, device=means.device)
        if times.numel() == 1:
            times = times.reshape(1, 1).expand(means.shape[0], 1)
        elif times.shape in ((means.shape[0],), (means.shape[0], 1)):
            times = times.reshape(-1, 1)
        else:
            raise ValueError(f"DeformationField: times has shape {tuple(times.shape)}, expected [N, 1], [N] or a "
                             f"scalar for N={means.shape[0]} means")
        chunk = self.config.chunk_size or max(1, means.shape[0])
        use_bf16 = self.config.mixed_precision and means.is_cuda
        precision = torch.autocast("cuda", dtype=torch.bfloat16) if use_bf16 else nullcontext()
        encode_and_mlp = self._encode_and_mlp
        if self.config.compile and means.is_cuda:
            if self._compiled_mlp is None:
                self._compiled_mlp = torch.compile(self._encode_and_mlp, dynamic=True)
            encode_and_mlp = self._compiled_mlp
        with precision:
            outputs = [encode_and_mlp(m, t) for m, t in zip(means.split(chunk), times.split(chunk))]
        return tuple(torch.cat(parts).to(means.dtype) for parts in zip(*outputs))  # type: ignore[return-value]


def deform_gaussians(means: Tensor, quats: Tensor, log_scales: Tensor, d_means: Tensor, d_quats: Tensor,
                     d_log_scales: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Apply a :class:`DeformationField`'s offsets to canonical Gaussians (see the module docstring).

    Args:
        means [N, 3], quats [N, 4] (w, x, y, z, any norm), log_scales [N, 3]: canonical Gaussians.
        d_means [N, 3], d_quats [N, 4], d_log_scales [N, 3]: offsets.

    Returns:
        deformed means [N, 3], quats [N, 4] (not unit; the rasterizer normalises) and log_scales [N, 3].
    """
    return means + d_means, F.normalize(quats, dim=-1) + d_quats, log_scales + d_log_scales
