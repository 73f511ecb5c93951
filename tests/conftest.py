"""Shared fixtures: the optional real data beside the checkout, and small generated scenes. The tests and their
subprocesses (``ns-train``, our CLIs) run this checkout's code and see the nerfstudio entry points that its
``pyproject.toml`` declares (``plugin_dist.py``), whatever the installed metadata says."""

from __future__ import annotations

import os
import shutil
import socket
import tempfile
from pathlib import Path

import pytest

from plugin_dist import plugin_pythonpath

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("SC4DGS_SHARED_DATA", ROOT.parent / "shared" / "data"))
_DIST_DIR = Path(tempfile.mkdtemp(prefix="sc4dgs-dist-"))
_PATCH = pytest.MonkeyPatch()


def pytest_configure(config: pytest.Config) -> None:
    _PATCH.setenv("PYTHONPATH", plugin_pythonpath(_DIST_DIR))  # subprocesses
    _PATCH.syspath_prepend(str(_DIST_DIR))  # this process (nerfstudio's discovery in eval_setup & co.)


def pytest_unconfigure(config: pytest.Config) -> None:
    _PATCH.undo()
    shutil.rmtree(_DIST_DIR, ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    """Tests marked ``cuda`` run only where torch sees a CUDA GPU (``bench/gpu_tests.sh`` runs them there)."""
    import torch

    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA GPU (run bench/gpu_tests.sh on a GPU machine)")
    for item in items:
        if "cuda" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` (real DAVIS clip, IQA reference pairs); the test skips where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared data not found at {SHARED_DATA} (set SC4DGS_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture
def no_network(monkeypatch):
    """Any socket connection or weight download fails the test (our code must work offline)."""
    import torch
    import torchvision.models._api

    def refuse(*args, **kwargs):
        raise AssertionError("network access attempted")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    monkeypatch.setattr(socket.socket, "connect_ex", refuse)
    monkeypatch.setattr(socket, "create_connection", refuse)
    monkeypatch.setattr(torch.hub, "load_state_dict_from_url", refuse)
    monkeypatch.setattr(torch.hub, "download_url_to_file", refuse)
    monkeypatch.setattr(torchvision.models._api, "load_state_dict_from_url", refuse)


@pytest.fixture(scope="session")
def small_orbit(tmp_path_factory) -> Path:
    """A 12-frame 96x72 synthetic orbit (images/, masks/, gt_transforms.json), generated once; tests that change it
    copy it first."""
    from sc4dgs_ns.synth.config import SynthConfig
    from sc4dgs_ns.synth.generate import generate_scene

    return generate_scene(SynthConfig(preset="orbit", width=96, height=72, num_frames=12, supersample=1, seed=0),
                          tmp_path_factory.mktemp("tiny") / "scene", show_progress=False)
