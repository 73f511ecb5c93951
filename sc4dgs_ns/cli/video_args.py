"""The video-decoding options that every command reading a scene takes (``--max-frames``, ``--target-fps``,
``--max-long-side-px``), as one base dataclass of their argument sets."""

from __future__ import annotations

from dataclasses import dataclass

from sc4dgs_ns.frames import VideoOptions


@dataclass(kw_only=True)
class VideoArgs:
    """How a video given as ``--data`` is decoded (see :class:`sc4dgs_ns.frames.VideoOptions`)."""

    max_frames: int = 0
    """Video input: keep at most this many frames, evenly spread over the clip (0: every frame)."""
    target_fps: float = 0.0
    """Video input: decode at this frame rate (0: the video's own)."""
    max_long_side_px: int = 960
    """Video input: resize frames whose long side is larger (0: keep the video's size). Image folders are read as
    given."""

    def video_options(self) -> VideoOptions:
        """These options as the decoder takes them."""
        return VideoOptions(max_frames=self.max_frames, target_fps=self.target_fps,
                            max_long_side_px=self.max_long_side_px)
