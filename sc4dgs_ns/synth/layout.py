"""What is in a synthetic scene: the room layout and the objects' motion over time, built from a config."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sc4dgs_ns.synth.config import FPS, SynthConfig
from sc4dgs_ns.synth.paths import SCENE_TARGET, camera_path
from sc4dgs_ns.synth.scene import ObjectsFrame, StaticScene
from sc4dgs_ns.synth.texture import Texture, make_texture

ROOM_LO = np.array([-5.0, -1.5, -5.0])
ROOM_HI = np.array([5.0, 3.0, 5.5])
BOXES_LO = np.array([[-2.3, -1.5, -2.0], [0.9, -1.5, -3.2], [1.9, -1.5, 0.5], [-3.8, -1.5, -0.4]])
BOXES_HI = np.array([[-1.3, -0.3, -1.0], [2.3, -0.5, -2.4], [2.5, -0.9, 1.1], [-3.0, 0.3, 0.4]])
PILLARS = np.array([[-3.0, -3.2, 0.35], [3.2, -0.5, 0.3], [0.4, -4.2, 0.25]])
WALL_COLOURS = np.array([
    [0.80, 0.62, 0.50], [0.55, 0.62, 0.85], [0.65, 0.60, 0.58], [0.90, 0.85, 0.75], [0.75, 0.70, 0.80],
    [0.85, 0.75, 0.55],
])  # x-lo, x-hi, floor, ceiling, back (z-lo), front (z-hi)
MARKER_RADIUS = 0.05
TEXTURE_MIN_PIXELS = 4.0
"""Finest texture period, in pixels at the far depth of the near content (:attr:`LayoutGeometry.far_depth_m`):
keeps every wave under the Nyquist rate."""
FAR_DEPTH_M = 6.0
"""That depth for the furnished room."""


@dataclass
class LayoutGeometry:
    """Room box, boxes and pillars of one layout, and the depths its textures are band-limited for."""

    room_lo: np.ndarray  # [3]
    room_hi: np.ndarray  # [3]
    boxes_lo: np.ndarray  # [B, 3]
    boxes_hi: np.ndarray  # [B, 3]
    pillars: np.ndarray  # [P, 3] (x, z, radius)
    far_depth_m: float  # farthest depth of the boxes, pillars and (at wall_texture_scale 1) walls
    wall_texture_scale: float = 1.0  # walls use texture coordinates scaled by this (< 1: coarser, for far walls)


LAYOUTS = {
    "room": LayoutGeometry(ROOM_LO, ROOM_HI, BOXES_LO, BOXES_HI, PILLARS, FAR_DEPTH_M),
    "box_room": LayoutGeometry(ROOM_LO, ROOM_HI, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), FAR_DEPTH_M),
    "facade": LayoutGeometry(np.array([-40.0, -1.5, -2.5]), np.array([40.0, 30.0, 40.0]),
                             np.array([[0.5, -1.5, -1.2]]), np.array([[1.1, -0.9, -0.6]]), np.zeros((0, 3)), 9.0),
    "distant": LayoutGeometry(np.array([-40.0, -20.0, -40.0]), np.array([40.0, 25.0, 45.0]),
                              np.array([[-0.8, -1.5, -0.6], [0.6, -1.2, -1.2]]),
                              np.array([[-0.1, -0.6, 0.1], [1.2, -0.4, -0.6]]),
                              np.array([[-1.3, -0.4, 0.15]]), 6.0, wall_texture_scale=0.1),
}
"""Static content per :attr:`SynthConfig.layout`: the furnished room, the same room with only its flat walls, a
facade 6 m away with a floor and one small box in front, a background 40-60 m away with a few near objects."""


def build_static_scene(config: SynthConfig, rng: np.random.Generator) -> StaticScene:
    """Room, boxes, pillars and (optional) markers of the config's layout, with a texture band-limited for the
    config's focal length."""
    focal = config.resolved_focal_px()
    layout = LAYOUTS[config.layout]
    texture = make_texture(rng, min_period_m=TEXTURE_MIN_PIXELS * layout.far_depth_m / focal, max_period_m=2.4,
                           style=config.texture)
    num_extra = len(BOXES_LO) + len(PILLARS)
    extra_colours = rng.uniform(0.35, 0.9, (num_extra, 3))
    extra_colours[:, 1] = np.minimum(extra_colours[:, 1], extra_colours[:, [0, 2]].max(axis=1))
    extra_colours = np.concatenate([extra_colours[: len(layout.boxes_lo)],
                                    extra_colours[len(BOXES_LO): len(BOXES_LO) + len(layout.pillars)]])
    markers = []
    while len(markers) < config.num_markers:
        p = rng.uniform([-2.0, -1.0, -2.0], [2.0, 1.2, 1.8])
        inside_box = np.any(np.all((p > layout.boxes_lo - 0.1) & (p < layout.boxes_hi + 0.1), axis=1))
        inside_pillar = np.any(np.hypot(p[0] - layout.pillars[:, 0], p[2] - layout.pillars[:, 1])
                               < layout.pillars[:, 2] + 0.1)
        if not (inside_box or inside_pillar):
            markers.append(p)
    return StaticScene(
        room_lo=layout.room_lo.copy(), room_hi=layout.room_hi.copy(), boxes_lo=layout.boxes_lo.copy(),
        boxes_hi=layout.boxes_hi.copy(), pillars=layout.pillars.copy(), markers=np.array(markers).reshape(-1, 3),
        marker_radius=MARKER_RADIUS, colours=np.concatenate([WALL_COLOURS, extra_colours]).astype(np.float32),
        texture=texture, wall_texture_scale=layout.wall_texture_scale,
    )


def _axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations ``[N, 3, 3]`` about unit ``axis`` ``[3]`` by ``angle`` ``[N]`` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    s, c = np.sin(angle)[:, None, None], np.cos(angle)[:, None, None]
    return np.eye(3) + s * k + (1 - c) * (k @ k)


@dataclass
class ObjectMotion:
    """Trajectories of the moving ellipsoids over all frames."""

    centres: np.ndarray  # [N, K, 3] world
    rotations: np.ndarray  # [N, K, 3, 3] local-to-world
    radii: np.ndarray  # [N, K, 3] semi-axes (metres)
    base_radii: np.ndarray  # [K, 3]
    texture_offsets: np.ndarray  # [K, 3]
    colours: np.ndarray  # [K, 3]
    texture: Texture

    def frame(self, i: int) -> ObjectsFrame:
        """The objects at frame ``i``."""
        return ObjectsFrame(self.centres[i], self.rotations[i], self.radii[i], self.base_radii,
                            self.texture_offsets, self.colours, self.texture)


CROSS_DEPTH_FRACTION = 0.6
"""The crossing object moves at this fraction of the mid-clip camera's distance to the scene centre."""
CROSS_WIDTH_FRACTION = 1.0 / 3.0
"""Its diameter, as a fraction of the frame width at that depth."""
CROSS_TRAVEL = 1.3
"""Its path spans this many times the frame width at that depth (it enters and leaves the view)."""


def crossing_path(config: SynthConfig) -> tuple[np.ndarray, float]:
    """Centres ``[N, 3]`` (world) and radius (metres) of one large object crossing the view of the preset's
    mid-clip camera from left to right, at constant speed over the clip, in front of the scene centre."""
    n = config.resolved_num_frames()
    w2c = camera_path(config.preset, n)[n // 2]  # [4, 4]
    rot = w2c[:3, :3]
    eye = -rot.T @ w2c[:3, 3]
    right, forward = rot[0], rot[2]  # camera axes in world
    depth = CROSS_DEPTH_FRACTION * max(float((SCENE_TARGET - eye) @ forward), 1.0)
    view_width_m = depth * config.width / config.resolved_focal_px()
    half_travel = 0.5 * CROSS_TRAVEL * view_width_m
    s = np.linspace(-1.0, 1.0, n)[:, None]  # [N, 1]
    return eye + depth * forward + s * half_travel * right, 0.5 * CROSS_WIDTH_FRACTION * view_width_m


def build_object_motion(config: SynthConfig, rng: np.random.Generator) -> ObjectMotion:
    """Smooth motions (seconds at :data:`FPS`, so speed does not depend on the frame count): each ellipsoid's
    centre follows a Lissajous curve, its semi-axes pulse by +-20% and it spins about a random axis. With
    ``object_path='cross'`` one large ellipsoid crosses the view instead (:func:`crossing_path`)."""
    n, k = config.resolved_num_frames(), config.num_objects
    seconds = np.arange(n) / FPS  # [N]
    focal = config.resolved_focal_px()
    texture = make_texture(rng, min_period_m=TEXTURE_MIN_PIXELS * 4.0 / focal, max_period_m=0.8)
    if config.object_path == "cross":
        path, radius = crossing_path(config)
        base_radii = radius * np.array([[1.0, 1.2, 1.0]])  # [1, 3] upright
        spin = _axis_angle(np.array([0.0, 1.0, 0.0]), 0.5 * seconds)  # [N, 3, 3]
        colours = rng.uniform(0.45, 0.95, (1, 3))
        return ObjectMotion(path[:, None], spin[:, None], np.broadcast_to(base_radii, (n, 1, 3)).copy(), base_radii,
                            rng.uniform(-20, 20, (1, 3)), colours.astype(np.float32), texture)
    size = 1.0 if k <= 1 else 0.75
    centres = np.zeros((n, k, 3))
    rotations = np.zeros((n, k, 3, 3))
    radii = np.zeros((n, k, 3))
    base_radii = rng.uniform(0.3, 0.45, (k, 3)) * size
    for j in range(k):
        angle = 2 * np.pi * j / max(k, 1)
        rest = SCENE_TARGET + (0.0 if k == 1 else 1.0) * np.array([np.cos(angle), 0.3 * np.sin(angle),
                                                                   0.8 * np.sin(angle)])
        amplitude = np.array([0.5, 0.25, 0.4]) * size
        periods = rng.uniform(3.0, 5.0, 3)
        phases = rng.uniform(0, 2 * np.pi, 3)
        centres[:, j] = rest + amplitude * np.sin(2 * np.pi * seconds[:, None] / periods + phases)
        pulse_periods = rng.uniform(2.0, 3.5, 3)
        pulse_phases = rng.uniform(0, 2 * np.pi, 3)
        radii[:, j] = base_radii[j] * (1 + 0.2 * np.sin(2 * np.pi * seconds[:, None] / pulse_periods + pulse_phases))
        axis = rng.normal(size=3)
        start = _axis_angle(np.array([0.0, 1.0, 0.0]), rng.uniform(0, 2 * np.pi, 1))[0]
        rotations[:, j] = _axis_angle(axis / np.linalg.norm(axis), rng.uniform(0.4, 0.8) * seconds) @ start
    colours = rng.uniform(0.45, 0.95, (k, 3))
    colours[:, 1] = np.minimum(colours[:, 1], colours[:, [0, 2]].max(axis=1))
    return ObjectMotion(centres, rotations, radii, base_radii, rng.uniform(-20, 20, (k, 3)),
                        colours.astype(np.float32), texture)
