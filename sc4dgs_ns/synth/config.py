"""Configuration of a synthetic scene (:class:`SynthConfig`) and its per-preset defaults."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Optional

from sc4dgs_ns.errors import InputError

Preset = Literal["orbit", "rotate", "static", "long", "rig", "slow_orbit", "pan"]
Layout = Literal["room", "box_room", "facade", "distant"]
TextureStyle = Literal["waves", "patches", "bricks"]
ObjectPath = Literal["wander", "cross"]

PRESET_NUM_FRAMES = {"orbit": 60, "rotate": 60, "static": 40, "long": 800, "rig": 12, "slow_orbit": 120, "pan": 60}
"""Frames per preset when :attr:`SynthConfig.num_frames` is None."""

PRESET_FOCAL_OVER_WIDTH = {"orbit": 0.8, "rotate": 0.8, "static": 0.8, "long": 0.75, "rig": 0.8, "slow_orbit": 0.8, "pan": 0.8}
"""Focal length in units of the image width per preset when :attr:`SynthConfig.focal_px` is None."""

FPS = 30.0
"""Nominal frame rate: object motion is defined in seconds, so every preset moves objects at the same speed."""


@dataclass
class SynthConfig:
    """A deterministic synthetic dynamic scene: a textured room with boxes and pillars, moving deforming
    ellipsoids, and a camera path chosen by the preset."""

    preset: Preset = "orbit"
    """Camera path: 'orbit' (arc around the scene, strong parallax), 'rotate' (rotation-dominant, tiny translation),
    'static' (camera still, only the objects move), 'long' (800+ frames, slow orbit and translation), 'rig' (few
    cameras side by side over 4.8 m, each aimed at the scene, as from a multi-camera rig), 'slow_orbit' (a 16 degree
    arc over 120 frames: sub-pixel motion per frame), 'pan' (tripod pan: pure rotation)."""
    layout: Layout = "room"
    """Static content: 'room' (walls, boxes and pillars), 'box_room' (only the flat walls, floor and ceiling),
    'facade' (one large wall with a floor and a small box in front), 'distant' (a background 40-60 m away with a
    few near boxes and a pillar)."""
    texture: TextureStyle = "waves"
    """Static surface texture: 'waves' (band-limited plane waves and a soft checker), 'patches' (multi-octave
    value noise: irregular blobs) or 'bricks' (offset rows of bricks with their own shades and soft mortar)."""
    width: int = 320
    """Image width in pixels."""
    height: int = 240
    """Image height in pixels."""
    num_frames: Optional[int] = None
    """Number of frames (None: the preset's default; orbit 60, rotate 60, static 40, long 800, rig 12, slow_orbit 120, pan 60)."""
    focal_px: Optional[float] = None
    """Focal length in pixels, shared by fx and fy (None: the preset's default, 0.75-0.8 x width)."""
    noise_std: float = 0.0
    """Standard deviation of the Gaussian image noise, in 8-bit levels."""
    lighting_change: bool = False
    """Apply a slow global brightness change over time (a gain of up to +-20%)."""
    num_objects: int = 1
    """Number of moving, deforming textured ellipsoids (0-6)."""
    object_path: ObjectPath = "wander"
    """How the objects move: 'wander' (Lissajous curves around the scene centre, pulsing and spinning) or 'cross'
    (one large ellipsoid, about a third of the frame wide, crossing the camera's view from left to right once over
    the clip, slowly spinning; needs num_objects 1)."""
    camera_shake_m: float = 0.0
    """Standard deviation (metres) of random per-frame offsets of the camera centre (hand-held shake, rotation
    unchanged); 0 keeps the path smooth."""
    supersample: int = 3
    """Anti-aliasing: rays per pixel along each axis (3 = 3x3 rays averaged per pixel)."""
    seed: int = 0
    """Seed of the textures and of the object motions; the same seed gives byte-identical images."""
    num_markers: int = 0
    """Test aid: small static bright-green spheres at random positions (listed in gt.json) to check the cameras."""

    def resolved_num_frames(self) -> int:
        """Frame count after applying the preset default."""
        return int(self.num_frames) if self.num_frames is not None else PRESET_NUM_FRAMES[self.preset]

    def resolved_focal_px(self) -> float:
        """Focal length in pixels after applying the preset default."""
        if self.focal_px is not None:
            return float(self.focal_px)
        return PRESET_FOCAL_OVER_WIDTH[self.preset] * self.width

    def validate(self) -> None:
        """Raise :class:`InputError` naming the first bad option."""
        if self.preset not in PRESET_NUM_FRAMES:
            raise InputError(f"--preset: unknown preset {self.preset!r}; use one of {sorted(PRESET_NUM_FRAMES)}")
        if self.layout not in ("room", "box_room", "facade", "distant"):
            raise InputError(f"--layout: unknown layout {self.layout!r}; use room, box_room, facade or distant")
        if self.texture not in ("waves", "patches", "bricks"):
            raise InputError(f"--texture: unknown texture {self.texture!r}; use waves, patches or bricks")
        if self.width < 16 or self.height < 16:
            raise InputError(f"--width/--height: {self.width}x{self.height} is too small; use at least 16x16")
        if self.resolved_num_frames() < 2:
            raise InputError(f"--num-frames: {self.num_frames} is too few; use at least 2")
        if self.resolved_focal_px() <= 0:
            raise InputError(f"--focal-px: {self.focal_px} must be positive")
        if self.noise_std < 0:
            raise InputError(f"--noise-std: {self.noise_std} must be >= 0")
        if self.camera_shake_m < 0:
            raise InputError(f"--camera-shake-m: {self.camera_shake_m} must be >= 0")
        if not 0 <= self.num_objects <= 6:
            raise InputError(f"--num-objects: {self.num_objects} is out of range; use 0 to 6")
        if not 1 <= self.supersample <= 8:
            raise InputError(f"--supersample: {self.supersample} is out of range; use 1 to 8")
        if self.object_path not in ("wander", "cross"):
            raise InputError(f"--object-path: unknown path {self.object_path!r}; use wander or cross")
        if self.object_path == "cross" and self.num_objects != 1:
            raise InputError(f"--num-objects: {self.num_objects} with --object-path cross; the crossing object is "
                             "one ellipsoid: use --num-objects 1")
        if self.num_markers < 0:
            raise InputError(f"--num-markers: {self.num_markers} must be >= 0")
