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
