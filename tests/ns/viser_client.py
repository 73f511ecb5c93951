"""A minimal test-side client of the nerfstudio viewer, speaking viser 0.2's websocket protocol.

What a browser does, reduced to what a test needs: connect, send the viewport camera (``ViewerCameraMessage``),
change GUI inputs (``GuiUpdateMessage``, by label) and collect the frames the viewer renders
(``BackgroundImageMessage``). Each websocket message is msgpack: the client sends one message dict with a
``type`` key; the server sends a list of such dicts (viser's ``client_api_version=1`` windows). Viser places
nerfstudio's world scaled by :data:`VISER_SCALE` and, like ``ViewerCameraMessage``, uses OpenCV camera axes
(+z forward, -y up).
"""

from __future__ import annotations

import re
import subprocess
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Tuple

import cv2
import msgspec
import numpy as np
import websockets.exceptions
import websockets.sync.client

from sc4dgs_ns.geometry import quat_to_rotmat

VISER_SCALE = 10.0
"""Viser units per nerfstudio world unit (nerfstudio's ``VISER_NERFSTUDIO_SCALE_RATIO``)."""


@contextmanager
def ns_viewer(argv: List[str], env: Dict[str, str], cwd: Optional[Path] = None,
              timeout_s: float = 300.0) -> Iterator[str]:
    """Run a viewer command (``argv``: ``ns-viewer ...`` with the executable's path first) until it prints its
    websocket URL; yields that URL and always stops the process. Its output is printed when the block fails."""
    process = subprocess.Popen(argv, cwd=cwd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: List[str] = []
    reader = threading.Thread(target=lambda: lines.extend(process.stdout), daemon=True)
    reader.start()
    try:
        pattern = re.compile(r"ws://[\w.:-]+:\d+")  # viser moves on when a port is taken, and prints the one it bound
        deadline = time.monotonic() + timeout_s
        while not (url := next((m.group(0) for m in map(pattern.search, list(lines)) if m), None)):
            assert process.poll() is None, "ns-viewer exited:\n" + "".join(lines)[-3000:]
            assert time.monotonic() < deadline, "ns-viewer did not start:\n" + "".join(lines)[-3000:]
            time.sleep(0.2)
        yield url
    except BaseException:
        print("ns-viewer output:\n" + "".join(lines)[-4000:])  # shown by pytest with the failure
        raise
    finally:
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)
        reader.join(timeout=5)


@dataclass
class Frame:
    """One rendered frame received from the viewer."""

    rgb: np.ndarray  # [H, W, 3] uint8
    received_s: float
    """``time.monotonic()`` when it arrived."""
    media_type: str


@dataclass
class GuiInput:
    """A GUI input the server added (slider, number, checkbox, ...)."""

    id: str
    label: str
    kind: str
    """The add message's type, e.g. ``GuiAddSliderMessage``."""
    value: Any


@dataclass
class Frustum:
    """A camera frustum drawn in the scene (nerfstudio draws one per training camera)."""

    name: str
    fov: float
    """As nerfstudio sets it: ``2 atan(cx / fx)`` (radians)."""
    aspect: float
    """As nerfstudio sets it: ``cx / cy``."""
    wxyz: Optional[Tuple[float, float, float, float]] = None
    """Camera-to-world rotation, OpenCV camera axes, viser world."""
    position: Optional[Tuple[float, float, float]] = None
    """Camera centre in viser units (nerfstudio world x :data:`VISER_SCALE`)."""


def decode_image(data: bytes) -> np.ndarray:
    """RGB ``[H, W, 3]`` uint8 of a jpeg/png payload."""
    bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"undecodable image payload ({len(data)} bytes)")
    return bgr[:, :, ::-1].copy()


class ViserClient:
    """A websocket client of a viser server; a background thread reads and records every message.

    Use as a context manager (``with ViserClient(url) as client: ...``); all waits are bounded by timeouts.
    """

    def __init__(self, url: str, open_timeout_s: float = 10.0) -> None:
        self._ws = websockets.sync.client.connect(url, open_timeout=open_timeout_s, max_size=None)
        self._lock = threading.Condition()
        self._frames: List[Frame] = []
        self._gui: Dict[str, GuiInput] = {}
        self._frustums: Dict[str, Frustum] = {}
        self._error: Optional[BaseException] = None
        self._closed = False
        self._reader = threading.Thread(target=self._read_loop, daemon=True)
        self._reader.start()

    def __enter__(self) -> "ViserClient":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Close the connection and stop the reader thread."""
        self._closed = True
        self._ws.close()
        self._reader.join(timeout=5.0)

    def _read_loop(self) -> None:
        try:
            for raw in self._ws:
                window = msgspec.msgpack.decode(raw)
                with self._lock:
                    for message in window if isinstance(window, list) else [window]:
                        self._handle(message)
                    self._lock.notify_all()
        except websockets.exceptions.ConnectionClosed:
            pass
        except BaseException as exc:  # surfaced to the waiting test thread
            with self._lock:
                self._error = exc
                self._lock.notify_all()
        finally:
            with self._lock:
                self._closed = True
                self._lock.notify_all()

    def _handle(self, message: Dict[str, Any]) -> None:
        kind = message.get("type", "")
        if kind == "BackgroundImageMessage":
            self._frames.append(Frame(decode_image(message["rgb_bytes"]), time.monotonic(), message["media_type"]))
        elif kind.startswith("GuiAdd") and "value" in message and "label" in message:
            self._gui[message["id"]] = GuiInput(message["id"], message["label"], kind, message["value"])
        elif kind == "GuiUpdateMessage" and message["id"] in self._gui and "value" in message["updates"]:
            self._gui[message["id"]].value = message["updates"]["value"]
        elif kind == "CameraFrustumMessage":
            self._frustums[message["name"]] = Frustum(message["name"], message["fov"], message["aspect"])
        elif kind == "SetOrientationMessage" and message["name"] in self._frustums:
            self._frustums[message["name"]].wxyz = tuple(message["wxyz"])
        elif kind == "SetPositionMessage" and message["name"] in self._frustums:
            self._frustums[message["name"]].position = tuple(message["position"])

    def _wait(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while not predicate():
                if self._error is not None:
                    raise RuntimeError(f"viser client reader failed: {self._error!r}") from self._error
                left = deadline - time.monotonic()
                if self._closed or left <= 0:
                    state = "connection closed" if self._closed else f"timed out after {timeout_s:.0f} s"
                    raise TimeoutError(f"waiting for {what}: {state}")
                self._lock.wait(min(left, 0.1))

    def _send(self, message: Dict[str, Any]) -> None:
        self._ws.send(msgspec.msgpack.encode(message))

    def gui_input(self, label: str, timeout_s: float = 10.0) -> GuiInput:
        """The GUI input with this label (waits for the server to add it)."""
        self._wait(lambda: any(g.label == label for g in self._gui.values()), timeout_s, f"GUI input {label!r}")
        with self._lock:
            matches = [g for g in self._gui.values() if g.label == label]
        if len(matches) != 1:
            raise LookupError(f"{len(matches)} GUI inputs labelled {label!r}")
        return matches[0]

    def set_gui_value(self, label: str, value: Any, timeout_s: float = 10.0) -> None:
        """Set the value of the GUI input labelled ``label``, as a user moving it would."""
        handle = self.gui_input(label, timeout_s)
        self._send({"type": "GuiUpdateMessage", "id": handle.id, "updates": {"value": value}})
        with self._lock:
            handle.value = value

    def frustum(self, name: str, timeout_s: float = 10.0) -> Frustum:
        """The camera frustum called ``name`` (e.g. ``/cameras/camera_00000``), once it has a pose."""
        def posed() -> bool:
            frustum = self._frustums.get(name)
            return frustum is not None and frustum.wxyz is not None and frustum.position is not None

        self._wait(posed, timeout_s, f"camera frustum {name!r}")
        with self._lock:
            return self._frustums[name]

    def send_camera(self, wxyz: Tuple[float, float, float, float], position: Tuple[float, float, float],
                    fov: float, aspect: float) -> None:
        """Send the viewport camera: camera-to-world rotation ``wxyz`` (OpenCV axes) and centre ``position`` in
        viser units, vertical field of view ``fov`` (radians) and ``aspect`` = width / height."""
        R = quat_to_rotmat(np.asarray(wxyz, dtype=np.float64))  # [3, 3]
        position_v = np.asarray(position, dtype=np.float64)
        self._send({
            "type": "ViewerCameraMessage",
            "wxyz": [float(v) for v in wxyz],
            "position": [float(v) for v in position_v],
            "fov": float(fov),
            "aspect": float(aspect),
            "look_at": [float(v) for v in position_v + R[:, 2]],
            "up_direction": [float(v) for v in -R[:, 1]],
        })

    def send_frustum_camera(self, frustum: Frustum, aspect: Optional[float] = None) -> None:
        """Look through a training camera's frustum. The vertical field of view comes from nerfstudio's
        ``2 atan(cx / fx)`` and ``cx / cy`` (assuming ``fx == fy``); ``aspect`` (default: the frustum's) sets the
        viewport's width / height, hence the rendered frame's."""
        assert frustum.wxyz is not None and frustum.position is not None
        fov = 2.0 * float(np.arctan(np.tan(frustum.fov / 2.0) / frustum.aspect))
        self.send_camera(frustum.wxyz, frustum.position, fov, frustum.aspect if aspect is None else aspect)

    def frame_count(self) -> int:
        """Number of frames received so far."""
        with self._lock:
            return len(self._frames)

    def settled_frame(self, after: int, min_new: int = 1, shape: Optional[Tuple[int, ...]] = None,
                      quiet_s: float = 2.0, timeout_s: float = 60.0) -> Frame:
        """The last frame once at least ``min_new`` frames arrived after the first ``after`` ones, the last has
        ``shape`` (if given), and none came for ``quiet_s``: the viewer renders at low resolution first and stops
        after its full-resolution render."""
        def settled() -> bool:
            return (len(self._frames) >= after + min_new
                    and (shape is None or self._frames[-1].rgb.shape == tuple(shape))
                    and time.monotonic() - self._frames[-1].received_s >= quiet_s)

        what = f"{min_new} new frame(s){f' of shape {tuple(shape)}' if shape else ''} then {quiet_s:.1f} s quiet"
        self._wait(settled, timeout_s, what)
        with self._lock:
            return self._frames[-1]
