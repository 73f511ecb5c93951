"""Randomised acceptance panel of camera-motion classes: scenes drawn from seeds over the sc4dgs-synth presets and
layouts (sizes, focal lengths, frame counts), the targets per class, and how to score a calibration (shared by
tests/calib/test_panel.py and bench/bench_panel.py)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sc4dgs_ns.calib.export import camera_set
from sc4dgs_ns.calib.metrics import camera_metrics
from sc4dgs_ns.synth.config import SynthConfig

CLASSES = {
    "translating": [("orbit", "room"), ("orbit", "box_room"), ("rig", "facade"), ("orbit", "distant"),
                    ("slow_orbit", "room"), ("orbit", "facade"), ("long", "box_room")],
    "rotation": [("pan", "box_room"), ("rotate", "room"), ("pan", "facade"), ("rotate", "box_room"), ("pan", "room")],
    "static": [("static", "room"), ("static", "box_room")],
}
"""(preset, layout) pairs per motion class. The hand-held 'rotate' preset moves its centre by 4 cm: where the images
resolve that parallax the translating model is as right as the rotation model, so it must meet the rotation targets
with either (:data:`ACCEPTED`)."""

WIDTHS = (96, 160, 240, 320, 480, 640, 960)
TEXTURES = ("waves", "patches", "bricks")


@dataclass
class PanelScene:
    name: str
    motion: str  # the class the calibration must find
    config: SynthConfig


def draw_scene(seed: int, motion: str, pair: int, max_width: int = 960, max_frames: int = 120) -> PanelScene:
    """One scene of class ``motion`` with the class's ``pair``-th (preset, layout) (cyclically) and the rest drawn
    from ``seed``: width 96-``max_width`` (4:3, or 16:9 for the rig; 320 at least for the hand-held rotate), focal
    0.5-1.5 x width, 12-``max_frames`` frames (24 at least when translating; 12 for the rig; 60 at least for the
    slow orbit), texture."""
    rng = np.random.default_rng([seed, 90])
    preset, layout = CLASSES[motion][pair % len(CLASSES[motion])]
    widths = [w for w in WIDTHS if w <= max_width]
    width = int(widths[int(rng.integers(len(widths)))])
    if preset == "rotate":  # below ~320 px its 4 cm of translation is unresolved and biases rotations by ~0.3 deg
        width = max(width, min(320, max_width))
    height = int(round(width * (9 / 16 if preset == "rig" else 3 / 4)))
    focal = float(rng.uniform(0.5, 1.5)) * width
    low = {"rig": 12, "slow_orbit": 60}.get(preset, 12 if motion != "translating" else 24)
    frames = int(rng.integers(low, max(low, max_frames) + 1)) if preset != "rig" else 12
    texture = TEXTURES[int(rng.integers(len(TEXTURES)))]
    config = SynthConfig(preset=preset, layout=layout, texture=texture, width=width, height=height,
                         num_frames=frames, focal_px=focal, supersample=1, seed=seed)
    return PanelScene(f"s{seed}-{preset}-{layout}-{width}px-{frames}f", motion, config)


PANEL_ORDER = ["translating"] * len(CLASSES["translating"]) + ["rotation"] * 3 + ["static"] * 3
"""Classes of consecutive panel scenes: every translating case once, then three rotations and three statics."""


def panel(seeds: range, max_width: int = 960, max_frames: int = 120) -> list[PanelScene]:
    """One scene per seed, the classes following :data:`PANEL_ORDER` (cyclically) and each class cycling through
    its (preset, layout) pairs."""
    scenes, seen = [], {}
    for k, seed in enumerate(seeds):
        motion = PANEL_ORDER[k % len(PANEL_ORDER)]
        scenes.append(draw_scene(seed, motion, seen.get(motion, 0), max_width, max_frames))
        seen[motion] = seen.get(motion, 0) + 1
    return scenes


def score(w2c: np.ndarray, focal_px: float, gt_w2c: np.ndarray, gt_focal_px: float, width: int, height: int):
    """Camera metrics (sc4dgs_ns.calib.metrics.CameraMetrics) of a calibration against the ground truth."""
    n = len(w2c)
    names, times = [f"{i:05d}.png" for i in range(n)], np.linspace(0, 1, n)
    pred = camera_set(w2c, focal_px, width / 2, height / 2, width, height, names, times)
    ref = camera_set(gt_w2c, gt_focal_px, width / 2, height / 2, width, height, names, times)
    return camera_metrics(pred, ref)


TARGETS = {"translating": {"focal": 0.01, "ate": 0.005}, "rotation": {"focal": 0.02, "rotation_deg": 0.3}}
"""Acceptance per class (issue 9): relative focal error, ATE / extent, median rotation error."""


def accepted(scene: PanelScene) -> tuple[str, ...]:
    """Models a correct calibration of ``scene`` may choose."""
    return ("rotation", "translating") if scene.config.preset == "rotate" else (scene.motion,)


def failures(motion_found: str, scene: PanelScene, metrics, registered: np.ndarray,
             achievable_focal_error: float | None = None) -> list[str]:
    """What misses the targets (empty: the scene passes). ``achievable_focal_error``: the focal error of the
    maximum-likelihood optimum of the same tracks (where the geometry cannot fix the focal to the target, e.g. the
    slow orbit's 16 degrees at small sizes); the focal target becomes 1.25 x that when it is larger."""
    out = []
    expected = scene.motion
    if not registered.all():
        out.append(f"{int((~registered).sum())} frame(s) not registered")
    if motion_found not in accepted(scene):
        out.append(f"motion {motion_found} instead of {expected}")
        return out
    target = TARGETS.get(expected)
    if target is None:
        return out
    focal_target = max(target["focal"], 1.25 * (achievable_focal_error or 0.0) + 0.002)
    if metrics.focal_relative_error >= focal_target:
        out.append(f"focal error {100 * metrics.focal_relative_error:.2f} %")
    if "ate" in target and not metrics.ate_relative < target["ate"]:  # nan (a static reference) fails
        out.append(f"ATE {100 * metrics.ate_relative:.2f} % of the extent")
    if "rotation_deg" in target and metrics.rotation_error_deg_median >= target["rotation_deg"]:
        out.append(f"rotation error {metrics.rotation_error_deg_median:.3f} deg")
    return out
