"""Analytic scene content and numpy ray casting: a textured room (walls, floor, ceiling) with boxes and pillars,
optional marker spheres, and moving, deforming textured ellipsoids.

World axes: y up (floor at ``room_lo[1]``). Rays come from a pinhole camera (OpenCV ``w2c``) with directions
scaled so that the ray parameter ``t`` is the camera z depth.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from sc4dgs_ns.synth.texture import Texture, texture_albedo

LIGHT_DIRECTION = np.array([0.35, 1.0, 0.55]) / np.linalg.norm([0.35, 1.0, 0.55])
"""Unit vector towards the fixed directional light (world axes)."""

MARKER_RGB = np.array([0.05, 1.0, 0.05], dtype=np.float32)
"""Emissive colour of the marker spheres (no texture colour gets close to it)."""

_AMBIENT, _DIFFUSE = 0.65, 0.35
_NUM_WALLS = 6


@dataclass
class StaticScene:
    """Everything that does not move. Surface ids: walls 0-5, then boxes, pillars, markers."""

    room_lo: np.ndarray  # [3] inner corner of the room (the camera is inside it)
    room_hi: np.ndarray  # [3]
    boxes_lo: np.ndarray  # [B, 3] axis-aligned boxes
    boxes_hi: np.ndarray  # [B, 3]
    pillars: np.ndarray  # [P, 3] vertical cylinders floor to ceiling: (x, z, radius)
    markers: np.ndarray  # [Mk, 3] marker sphere centres
    marker_radius: float
    colours: np.ndarray  # [6 + B + P, 3] base colour of each wall, box and pillar
    texture: Texture  # evaluated at world coordinates
    wall_texture_scale: float = 1.0  # walls evaluate the texture at world coordinates times this


@dataclass
class ObjectsFrame:
    """The moving ellipsoids at one instant."""

    centres: np.ndarray  # [K, 3] world
    rotations: np.ndarray  # [K, 3, 3] local-to-world
    radii: np.ndarray  # [K, 3] current semi-axes (metres)
    base_radii: np.ndarray  # [K, 3] rest semi-axes: texture coordinates are unit-sphere points times these
    texture_offsets: np.ndarray  # [K, 3] shift in texture space so each object gets its own pattern
    colours: np.ndarray  # [K, 3] base colours
    texture: Texture  # evaluated at local coordinates


def ray_room(origin: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exit of rays ``[M, 3]`` starting inside the box ``[lo, hi]``: ``t`` ``[M]`` and wall id ``[M]``
    (2 * axis + (1 if the wall is at ``hi``))."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axis = np.where(dirs > 0, (hi - origin) / dirs, (lo - origin) / dirs)  # [M, 3]
    t_axis = np.where(np.isfinite(t_axis) & (t_axis > 0), t_axis, np.inf)
    axis = np.argmin(t_axis, axis=1)
    t = np.take_along_axis(t_axis, axis[:, None], 1)[:, 0]
    positive = np.take_along_axis(dirs, axis[:, None], 1)[:, 0] > 0
    return t, 2 * axis + positive


def ray_boxes(origin: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest entry of rays ``[M, 3]`` into boxes ``[B, 3]`` seen from outside: ``t`` ``[M]`` (inf = miss) and the
    box index ``[M]``."""
    if len(lo) == 0:
        return np.full(len(dirs), np.inf), np.zeros(len(dirs), dtype=np.int64)
    safe = np.where(np.abs(dirs) < 1e-12, 1e-12, dirs)  # [M, 3] no division by zero
    t_near = np.full((len(dirs), len(lo)), -np.inf)  # [M, B]
    t_far = np.full((len(dirs), len(lo)), np.inf)
    for axis in range(3):
        inv = 1.0 / safe[:, axis : axis + 1]  # [M, 1]
        t1 = (lo[:, axis] - origin[axis]) * inv  # [M, B]
        t2 = (hi[:, axis] - origin[axis]) * inv
        t_near = np.maximum(t_near, np.minimum(t1, t2))
        t_far = np.minimum(t_far, np.maximum(t1, t2))
    t = np.where((t_far >= t_near) & (t_near > 1e-9), t_near, np.inf)
    index = np.argmin(t, axis=1)
    return np.take_along_axis(t, index[:, None], 1)[:, 0], index


def ray_pillars(origin: np.ndarray, dirs: np.ndarray, pillars: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of rays ``[M, 3]`` on infinite vertical cylinders ``[P, 3]`` (x, z, radius) seen from outside."""
    if len(pillars) == 0:
        return np.full(len(dirs), np.inf), np.zeros(len(dirs), dtype=np.int64)
    ox = origin[0] - pillars[:, 0]  # [P]
    oz = origin[2] - pillars[:, 1]
    dx, dz = dirs[:, 0:1], dirs[:, 2:3]  # [M, 1]
    a = dx * dx + dz * dz  # [M, 1]
    b = 2 * (ox * dx + oz * dz)  # [M, P]
    c = ox * ox + oz * oz - pillars[:, 2] ** 2  # [P]
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    t = np.where((disc > 0) & (t > 1e-9) & (c > 0), t, np.inf)
    index = np.argmin(t, axis=1)
    return np.take_along_axis(t, index[:, None], 1)[:, 0], index


def ray_ellipsoids(
    origin: np.ndarray, dirs: np.ndarray, centres: np.ndarray, rotations: np.ndarray, radii: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit of rays ``[M, 3]`` on ellipsoids (centres ``[K, 3]``, local-to-world rotations ``[K, 3, 3]``,
    semi-axes ``[K, 3]``) seen from outside: ``t`` ``[M]`` (inf = miss) and the ellipsoid index ``[M]``."""
    if len(centres) == 0:
        return np.full(len(dirs), np.inf), np.zeros(len(dirs), dtype=np.int64)
    o_local = np.einsum("kji,kj->ki", rotations, origin - centres) / radii  # [K, 3]
    d_local = np.einsum("kji,mj->mki", rotations, dirs) / radii  # [M, K, 3]
    a = np.sum(d_local * d_local, axis=2)  # [M, K]
    b = 2 * np.sum(d_local * o_local, axis=2)
    c = np.sum(o_local * o_local, axis=1) - 1.0  # [K]
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        t = (-b - np.sqrt(disc)) / (2 * a)
    t = np.where((disc > 0) & (t > 1e-9) & (c > 0), t, np.inf)
    index = np.argmin(t, axis=1)
    return np.take_along_axis(t, index[:, None], 1)[:, 0], index


def trace(scene: StaticScene, objects: ObjectsFrame, origin: np.ndarray, dirs: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest surface along rays ``[M, 3]``: ``t`` ``[M]`` (inf = nothing), kind ``[M]`` (0 wall, 1 box, 2 pillar,
    3 marker, 4 object, -1 nothing) and the index within that kind ``[M]``."""
    t, index = ray_room(origin, dirs, scene.room_lo, scene.room_hi)
    kind = np.where(np.isfinite(t), 0, -1)
    marker_rot = np.broadcast_to(np.eye(3), (len(scene.markers), 3, 3))
    marker_radii = np.full((len(scene.markers), 3), scene.marker_radius)
    candidates = [
        ray_boxes(origin, dirs, scene.boxes_lo, scene.boxes_hi),
        ray_pillars(origin, dirs, scene.pillars),
        ray_ellipsoids(origin, dirs, scene.markers, marker_rot, marker_radii),
        ray_ellipsoids(origin, dirs, objects.centres, objects.rotations, objects.radii),
    ]
    for k, (t_k, index_k) in enumerate(candidates, start=1):
        closer = t_k < t
        t = np.where(closer, t_k, t)
        index = np.where(closer, index_k, index)
        kind = np.where(closer, k, kind)
    return t, kind, index


def shade(scene: StaticScene, objects: ObjectsFrame, origin: np.ndarray, dirs: np.ndarray, t: np.ndarray,
          kind: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Linear RGB ``[M, 3]`` in ``[0, 1]`` of the hits from :func:`trace` (Lambertian, fixed light; static colours
    depend only on the 3D point, so they are the same from every view)."""
    rgb = np.zeros((len(dirs), 3), dtype=np.float32)
    points = origin + t[:, None] * dirs  # [M, 3]
    normals = np.zeros_like(points)
    base = np.zeros_like(points)
    num_boxes = len(scene.boxes_lo)

    wall = kind == 0
    wall_axis = index[wall] // 2
    normals[wall, wall_axis] = np.where(index[wall] % 2 == 1, -1.0, 1.0)
    base[wall] = scene.colours[index[wall]]

    box = kind == 1
    p, lo, hi = points[box], scene.boxes_lo[index[box]], scene.boxes_hi[index[box]]
    face_dist = np.concatenate([np.abs(p - lo), np.abs(p - hi)], axis=1)  # [Mb, 6]
    face = np.argmin(face_dist, axis=1)
    normals[box, face % 3] = np.where(face < 3, -1.0, 1.0)
    base[box] = scene.colours[_NUM_WALLS + index[box]]

    pillar = kind == 2
    pil = scene.pillars[index[pillar]]
    radial = np.stack([points[pillar, 0] - pil[:, 0], np.zeros(len(pil)), points[pillar, 2] - pil[:, 1]], axis=1)
    normals[pillar] = radial / pil[:, 2:3]
    base[pillar] = scene.colours[_NUM_WALLS + num_boxes + index[pillar]]

    obj = kind == 4
    k = index[obj]
    rot = objects.rotations[k]  # [Mo, 3, 3]
    unit = np.einsum("mji,mj->mi", rot, points[obj] - objects.centres[k]) / objects.radii[k]  # [Mo, 3]
    grad = np.einsum("mij,mj->mi", rot, unit / objects.radii[k])
    normals[obj] = grad / np.linalg.norm(grad, axis=1, keepdims=True)
    base[obj] = objects.colours[k]

    static = wall | box | pillar
    lambert = (_AMBIENT + _DIFFUSE * np.clip(normals @ LIGHT_DIRECTION, 0.0, None)).astype(np.float32)[:, None]
    if static.any():
        coords = points * np.where(wall, scene.wall_texture_scale, 1.0)[:, None]
        rgb[static] = texture_albedo(scene.texture, coords[static], base[static]) * lambert[static]
    if obj.any():
        local = unit * objects.base_radii[k] + objects.texture_offsets[k]
        rgb[obj] = texture_albedo(objects.texture, local, base[obj]) * lambert[obj]
    rgb[kind == 3] = MARKER_RGB
    return rgb


def pixel_rays(w2c: np.ndarray, K: np.ndarray, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre ``[3]`` and world ray directions ``[M, 3]`` through pixel coordinates ``uv`` ``[M, 2]``
    (project convention), scaled so the ray parameter is the camera z depth."""
    rot = w2c[:3, :3]
    cam = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))], axis=1)
    return -rot.T @ w2c[:3, 3], cam @ rot


def _markers_in_view(scene: StaticScene, w2c: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    """The marker centres ``[Mk', 3]`` whose sphere can touch the image (culling only; it does not change pixels)."""
    cam = scene.markers @ w2c[:3, :3].T + w2c[:3, 3]  # [Mk, 3]
    ahead = cam[:, 2] > scene.marker_radius
    z = np.where(ahead, cam[:, 2], 1.0)
    u = K[0, 0] * cam[:, 0] / z + K[0, 2]
    v = K[1, 1] * cam[:, 1] / z + K[1, 2]
    margin = 2.0 * K[0, 0] * scene.marker_radius / np.maximum(z - scene.marker_radius, 1e-6) + 2.0
    inside = (u > -margin) & (u < width + margin) & (v > -margin) & (v < height + margin)
    return scene.markers[ahead & inside]


def render_frame(scene: StaticScene, objects: ObjectsFrame, w2c: np.ndarray, K: np.ndarray, width: int,
                 height: int, supersample: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render one view.

    Returns:
        rgb ``[H, W, 3]`` float32 in ``[0, 1]`` (mean of ``supersample**2`` rays per pixel), depth ``[H, W]``
        float32 (camera z at the pixel centre, inf = nothing) and object id ``[H, W]`` int16 (index of the moving
        object hit at the pixel centre, -1 = static or nothing).
    """
    scene = replace(scene, markers=_markers_in_view(scene, w2c, K, width, height))
    v, u = np.meshgrid(np.arange(height, dtype=np.float64), np.arange(width, dtype=np.float64), indexing="ij")
    corner = np.stack([u.ravel(), v.ravel()], axis=1)  # [H*W, 2] top-left corner of each pixel
    rgb = np.zeros((height * width, 3), dtype=np.float64)
    for dy in (np.arange(supersample) + 0.5) / supersample:
        for dx in (np.arange(supersample) + 0.5) / supersample:
            origin, dirs = pixel_rays(w2c, K, corner + [dx, dy])
            t, kind, index = trace(scene, objects, origin, dirs)
            rgb += shade(scene, objects, origin, dirs, t, kind, index)
    rgb /= supersample**2
    origin, dirs = pixel_rays(w2c, K, corner + 0.5)
    t, kind, index = trace(scene, objects, origin, dirs)
    object_id = np.where(kind == 4, index, -1)
    return (rgb.reshape(height, width, 3).astype(np.float32), t.reshape(height, width).astype(np.float32),
            object_id.reshape(height, width).astype(np.int16))
