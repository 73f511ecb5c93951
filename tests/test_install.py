"""After ``scripts/install.sh``: the pinned stack imports, the plugin is registered and our weights are present."""

from __future__ import annotations

from importlib.metadata import entry_points, version

import cv2
import numpy as np
import torch


def test_pinned_versions_import():
    import gsplat
    import nerfstudio  # noqa: F401

    assert cv2.__version__ == "4.10.0"  # nerfstudio's opencv-python-headless pin (we use no contrib module)
    assert gsplat.__version__ == "1.4.0"
    assert version("nerfstudio") == "1.1.5"
    assert torch.__version__ >= "2.6"
    assert int(np.__version__.split(".")[0]) < 2


def test_plugin_registered_and_lpips_weights_installed():
    assert "sc4dgs" in {ep.name for ep in entry_points(group="nerfstudio.method_configs")}
    from sc4dgs_ns.eval.lpips import lpips_weights_path

    assert lpips_weights_path().stat().st_size > 1_000_000
