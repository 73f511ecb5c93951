"""Procedural colour texture of 3D surface coordinates, in three styles.

* ``waves`` (band-limited, no aliasing by design): the luminance is a soft-clipped sum of random plane waves over
  several octaves (blobs at every scale) plus a soft checker (strong corners).
* ``patches``: multi-octave value noise (random values on rotated lattices, smoothly interpolated) with cells no
  finer than the band limit: irregular blobs without the waves' periodicity.
* ``bricks``: offset rows of bricks, each with its own shade and a little value noise, separated by soft mortar
  whose edges are no sharper than the band limit.

A low-frequency field adds colour variation. The texture is a pure function of the 3D coordinate, so a static
surface has the same colour in every view.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass
class Texture:
    """Parameters of one procedural texture (all wave vectors in radians per metre)."""

    waves: np.ndarray  # [K, 3] luminance plane-wave vectors
    phases: np.ndarray  # [K]
    amplitudes: np.ndarray  # [K] weights, normalised so the sum has unit variance
    checker_waves: np.ndarray  # [3, 3] three orthogonal checker directions
    checker_phases: np.ndarray  # [3]
    chroma_waves: np.ndarray  # [C, 3] low-frequency colour waves
    chroma_phases: np.ndarray  # [C]
    chroma_rgb: np.ndarray  # [C, 3] colour direction of each colour wave
    style: str = "waves"  # "waves", "patches" or "bricks"
    cell_sizes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))  # [O] value-noise cells (m)
    cell_rotations: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3), np.float32))  # [O, 3, 3]
    cell_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))  # [O, 3]
    brick_size: np.ndarray = field(default_factory=lambda: np.ones(3, np.float32))  # [3] length, height, - (m)
    edge_m: float = 0.0  # width of the smooth mortar edge (m): the band limit


def _unit_vectors(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def make_texture(
    rng: np.random.Generator, min_period_m: float, max_period_m: float, num_octaves: int = 7,
    waves_per_octave: int = 5, style: str = "waves",
) -> Texture:
    """Random texture with wave periods from ``max_period_m`` down by ``num_octaves`` halvings (metres), keeping
    only waves of period >= ``min_period_m``.

    Pick ``min_period_m`` as a few pixels at the farthest depth of interest: nothing finer is ever drawn. The
    random draws do not depend on ``min_period_m``, so a smaller render of the same seed shows the same texture
    without its finest octaves. ``style`` other than "waves" draws its own parameters after the waves' (so the
    waves of a seed are the same in every style).
    """
    periods = np.repeat(max_period_m * 0.5 ** np.arange(num_octaves), waves_per_octave)
    periods = periods * rng.uniform(0.85, 1.15, len(periods))
    directions = _unit_vectors(rng, len(periods))
    phases = rng.uniform(0, 2 * np.pi, len(periods))
    keep = periods >= min_period_m
    if not keep.any():
        keep = periods == periods.max()
        periods = np.maximum(periods, min_period_m)
    periods, directions, phases = periods[keep], directions[keep], phases[keep]
    waves = directions * (2 * np.pi / periods)[:, None]
    amplitudes = (periods / max_period_m) ** 0.4
    amplitudes /= np.sqrt(0.5 * np.sum(amplitudes**2))
    checker_period = max(0.8, 2.5 * min_period_m)
    basis = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    num_chroma = 6
    chroma_periods = rng.uniform(0.6, 1.0, num_chroma) * max_period_m
    chroma_rgb = rng.normal(size=(num_chroma, 3))
    chroma_rgb -= chroma_rgb.mean(axis=1, keepdims=True)
    texture = Texture(
        waves=waves.astype(np.float32),
        phases=phases.astype(np.float32),
        amplitudes=amplitudes.astype(np.float32),
        checker_waves=(basis * (2 * np.pi / checker_period)).astype(np.float32),
        checker_phases=rng.uniform(0, 2 * np.pi, 3).astype(np.float32),
        chroma_waves=(_unit_vectors(rng, num_chroma) * (2 * np.pi / chroma_periods)[:, None]).astype(np.float32),
        chroma_phases=rng.uniform(0, 2 * np.pi, num_chroma).astype(np.float32),
        chroma_rgb=(chroma_rgb / np.sqrt(num_chroma)).astype(np.float32),
    )
    if style == "waves":
        return texture
    cells = max_period_m * 0.5 ** np.arange(num_octaves) * rng.uniform(0.8, 1.2, num_octaves)
    cells = cells[cells >= 1.5 * min_period_m] if (cells >= 1.5 * min_period_m).any() else cells[:1]
    rotations = np.stack([np.linalg.qr(rng.normal(size=(3, 3)))[0] for _ in cells])
    brick_length = max(0.45, 12 * min_period_m) * rng.uniform(0.9, 1.1)
    return replace(texture, style=style, cell_sizes=cells.astype(np.float32),
                   cell_rotations=rotations.astype(np.float32),
                   cell_offsets=rng.uniform(0, 100, (len(cells), 3)).astype(np.float32),
                   brick_size=np.array([brick_length, 0.45 * brick_length, brick_length], np.float32),
                   edge_m=float(min_period_m))


def _lattice_hash(cells: np.ndarray) -> np.ndarray:
    """Pseudo-random value in [0, 1) ``[M]`` of integer lattice cells ``[M, 3]`` (float64)."""
    h = np.sin(cells @ np.array([12.9898, 78.233, 37.719]) + 0.5 * np.sin(cells @ np.array([3.1, 7.7, 1.3])))
    h = h * 43758.5453
    return h - np.floor(h)


def _value_noise(p: np.ndarray, cell: float, rotation: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Smoothly interpolated lattice noise ``[M]`` in [-1, 1] of points ``[M, 3]`` on a rotated lattice of ``cell``
    metres."""
    q = p.astype(np.float64) @ rotation.T.astype(np.float64) / cell + offset
    base = np.floor(q)
    frac = q - base
    w = frac * frac * (3 - 2 * frac)  # smoothstep weights [M, 3]
    total = np.zeros(len(p))
    for corner in np.ndindex(2, 2, 2):
        c = np.array(corner, np.float64)
        weight = np.prod(np.where(c > 0, w, 1 - w), axis=1)
        total += weight * _lattice_hash(base + c)
    return 2 * total - 1


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _luminance(texture: Texture, p: np.ndarray) -> np.ndarray:
    """Luminance ``[M]`` in about [0.1, 0.95] of the non-wave styles at points ``[M, 3]`` (metres)."""
    octaves = [_value_noise(p, c, r, o) for c, r, o in zip(texture.cell_sizes, texture.cell_rotations,
                                                             texture.cell_offsets)]
    noise = np.sum(octaves, axis=0) / np.sqrt(len(octaves))  # every octave equally strong: detail at all scales
    if texture.style == "patches":
        return 0.5 + 0.42 * np.tanh(3.0 * noise)
    length, height = float(texture.brick_size[0]), float(texture.brick_size[1])
    # rows along y; along a row, x + z (the horizontal position on walls facing z or x; planks on the floor)
    row = np.floor(p[:, 1].astype(np.float64) / height)
    along = (p[:, 0] + p[:, 2]).astype(np.float64) / length + 0.5 * (row % 2)  # running bond
    cell = np.stack([np.floor(along), row, np.zeros_like(row)], axis=1)
    frac = np.stack([along - cell[:, 0], p[:, 1] / height - row], axis=1)
    edge = texture.edge_m / np.array([length, height])  # mortar edge in brick units
    inside = np.prod(_smoothstep(np.minimum(frac, 1 - frac) / edge), axis=1)  # 0 at a joint, 1 inside a brick
    shade = 0.35 + 0.5 * _lattice_hash(cell)
    return 0.2 + inside * (shade - 0.05 + 0.1 * noise)


def texture_albedo(texture: Texture, points: np.ndarray, base_rgb: np.ndarray) -> np.ndarray:
    """Albedo ``[M, 3]`` in ``[0.03, 0.97]`` at texture coordinates ``points`` ``[M, 3]`` (metres) of surfaces
    whose base colour is ``base_rgb`` ``[M, 3]``."""
    p = points.astype(np.float32)
    if texture.style == "waves":
        noise = np.sin(p @ texture.waves.T + texture.phases) @ texture.amplitudes  # [M]
        squares = np.tanh(1.5 * np.sin(p @ texture.checker_waves.T + texture.checker_phases))  # [M, 3]
        checker = (squares[:, 0] * squares[:, 1] + squares[:, 1] * squares[:, 2] + squares[:, 2] * squares[:, 0]) / 3
        luminance = 0.5 + 0.34 * np.tanh(1.5 * noise) + 0.18 * checker  # [M]
    else:
        luminance = _luminance(texture, points)
    chroma = np.sin(p @ texture.chroma_waves.T + texture.chroma_phases) @ texture.chroma_rgb  # [M, 3]
    albedo = base_rgb * (0.35 + 0.9 * luminance[:, None]) + 0.08 * chroma
    return np.clip(albedo, 0.03, 0.97).astype(np.float32)
