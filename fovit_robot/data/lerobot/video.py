"""The camera frames as video: the codecs (:data:`VIDEO_CODECS`), decoding an episode's frames at
its timestamps, writing consecutive episodes into size-rotated MP4 files, probing a written file.

PyAV is imported on first use (the optional extra ``fovit[lerobot]``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from fovit.files import UntrustedFileError, regular_file
from fovit_robot.data.lerobot.layout import (
    VIDEO_PATH,
    LeRobotFormatError,
    chunk_file,
    json_number,
    require,
)

__all__ = ["VIDEO_CODECS", "VideoCodec"]


@dataclass(frozen=True)
class VideoCodec:
    """How the left-eye frames are encoded (a PyAV/FFmpeg encoder and its options).

    Attributes:
        encoder: FFmpeg encoder name.
        pix_fmt: pixel format handed to the encoder.
        options: encoder options (strings, as FFmpeg takes them).
        lossless: decoding gives back the exact RGB pixels.
        even_size: the pixel format subsamples chroma, so height and width must be even.
    """

    encoder: str
    pix_fmt: str
    options: dict[str, str] = field(default_factory=dict)
    lossless: bool = False
    even_size: bool = True


VIDEO_CODECS = {
    # LeRobot's own default encoder settings (libsvtav1, yuv420p, GOP 2, CRF 30, preset 12).
    "av1": VideoCodec("libsvtav1", "yuv420p", {"g": "2", "crf": "30", "preset": "12"}),
    "h264": VideoCodec("libx264", "yuv420p", {"g": "2", "crf": "23", "preset": "medium"}),
    # H.264 in RGB at quantiser 0: bit-exact frames, about 15x the size of "av1".
    "lossless": VideoCodec(
        "libx264rgb", "rgb24", {"g": "2", "qp": "0"}, lossless=True, even_size=False
    ),
}


def quiet_encoders() -> None:
    # libsvtav1 prints its whole configuration to stderr unless told otherwise (its env knob).
    os.environ.setdefault("SVT_LOG", "1")


def decode_video(
    path: Path,
    times: np.ndarray,
    tolerance_s: float,
    image_size: tuple[int, int],
    episode_index: int,
) -> np.ndarray:
    """Frames of ``path`` at ``times`` (seconds in the file), (T, H, W, 3) uint8 RGB.

    Seeks to the keyframe before the first time and decodes forward; each wanted time must be
    matched by one frame within ``tolerance_s``.
    """
    av = require("av")
    try:
        regular_file(path, f"the video of episode {episode_index}")
    except FileNotFoundError:
        missing = f"video file of episode {episode_index} is missing"
        raise LeRobotFormatError(path, missing) from None
    except UntrustedFileError as error:
        raise LeRobotFormatError(path, str(error)) from None
    height, width = image_size
    found = np.zeros(len(times), dtype=bool)
    first, last = times[0] - tolerance_s, times[-1] + tolerance_s
    try:
        with av.open(str(path)) as container:
            if not container.streams.video:
                raise LeRobotFormatError(path, "holds no video stream")
            stream = container.streams.video[0]
            if (stream.height, stream.width) != (height, width):
                raise LeRobotFormatError(
                    path,
                    f"video is {stream.height}x{stream.width}, info.json says {height}x{width}",
                )
            # allocated only once the video's own header agrees with info.json
            images = np.empty((len(times), height, width, 3), dtype=np.uint8)
            if first > 0:
                container.seek(
                    max(int(math.floor(first / stream.time_base)), 0), stream=stream, backward=True
                )
            for frame in container.decode(stream):
                if frame.pts is None:
                    continue
                time = float(frame.pts * stream.time_base)
                if time < first:
                    continue
                if time > last:
                    break
                nearest = int(np.argmin(np.abs(times - time)))
                if abs(times[nearest] - time) <= tolerance_s and not found[nearest]:
                    images[nearest] = frame.to_ndarray(format="rgb24")
                    found[nearest] = True
    except av.error.FFmpegError as error:
        raise LeRobotFormatError(path, f"video does not decode ({error})") from error
    if not found.all():
        missing = np.flatnonzero(~found)
        raise LeRobotFormatError(
            path,
            f"episode {episode_index}: {int(found.sum())} of {len(times)} frames found between "
            f"{times[0]:.4f} s and {times[-1]:.4f} s (frame {missing[0]} at "
            f"{times[missing[0]]:.4f} s is not there within {tolerance_s} s): the video and the "
            "data do not match",
        )
    return images


class RotatingVideo:
    """Frames of consecutive episodes concatenated into ``videos/<key>/chunk-XXX/file-XXX.mp4``,
    one constant-rate stream per file; a new file starts when the current one reaches
    ``limit_mb``."""

    def __init__(
        self, root: Path, key: str, codec: VideoCodec, fps: float, limit_mb: float, chunks_size: int
    ) -> None:
        self.root, self.key, self.codec = root, key, codec
        self.rate = Fraction(fps).limit_denominator(1_000_000)
        self.limit = limit_mb * 1024 * 1024
        self.chunks_size = chunks_size
        self.position = -1
        self.container: Any = None
        self.stream: Any = None
        self.path: Path | None = None
        self.frames = 0  # frames already in the current file
        self.first_path: Path | None = None

    def write(self, images: np.ndarray) -> dict[str, Any]:
        av = require("av")
        # FFmpeg creates the file at the first muxed packet (encoders buffer a few frames).
        if (
            self.container is not None
            and self.path.exists()
            and self.path.stat().st_size >= self.limit
        ):
            self.close()
        if self.container is None:
            self.position += 1
            self.path = self.root / VIDEO_PATH.format(
                video_key=self.key, **chunk_file(self.position, self.chunks_size)
            )
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.first_path = self.first_path or self.path
            self.container = av.open(str(self.path), "w", format="mp4")
            stream = self.container.add_stream(
                self.codec.encoder, rate=self.rate, options=dict(self.codec.options)
            )
            stream.height, stream.width = images.shape[1:3]
            stream.pix_fmt = self.codec.pix_fmt
            stream.time_base = 1 / self.rate
            self.stream = stream
            self.frames = 0
        start = self.frames
        for image in images:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            frame.pts = self.frames
            self.container.mux(self.stream.encode(frame))
            self.frames += 1
        return {
            **chunk_file(self.position, self.chunks_size),
            "from_timestamp": float(start / self.rate),
            "to_timestamp": float(self.frames / self.rate),
        }

    def close(self) -> None:
        if self.container is not None:
            self.container.mux(self.stream.encode(None))
            self.container.close()
            self.container = None


def probe_video(path: Path) -> dict[str, Any]:
    """The ``info`` block of a video feature, read back from the written file."""
    av = require("av")
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return {
            "video.height": stream.height,
            "video.width": stream.width,
            "video.codec": stream.codec_context.codec.canonical_name,
            "video.pix_fmt": stream.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": json_number(float(stream.average_rate)),
            "video.channels": 3,
            "has_audio": False,
        }
