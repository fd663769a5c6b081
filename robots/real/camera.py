"""The camera through OpenCV: a device index or a video file (tests), JPEG frames at up to `max_fps`."""

from __future__ import annotations

import cv2


class OpenCvCamera:
    def __init__(self, source: int | str, max_fps: float = 10.0, jpeg_quality: int = 80, loop: bool = True,
                 size: tuple[int, int] | None = (320, 240)):
        """loop: a video file starts again at its end (a device never ends). size: frames are scaled to
        this (w, h) before encoding; the recording and the backbone need no more."""
        self.source = source
        self.cap = cv2.VideoCapture(source)
        if not self.cap.isOpened():
            raise ValueError(f"cannot open camera {source!r}: give a device index (0) or a readable video file")
        self.min_period_ns = int(1e9 / max_fps)
        self.quality = jpeg_quality
        self.loop = loop and isinstance(source, str)
        self.size = size
        self._last_ns: int | None = None
        self.frames = 0

    def grab(self, now_ns: int) -> bytes | None:
        if self._last_ns is not None and now_ns - self._last_ns < self.min_period_ns:
            return None
        ok, frame = self.cap.read()
        if not ok and self.loop:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            ok, frame = self.cap.read()
        if not ok:
            return None
        if self.size is not None and (frame.shape[1], frame.shape[0]) != self.size:
            frame = cv2.resize(frame, self.size, interpolation=cv2.INTER_AREA)
        ok, jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            return None
        self._last_ns = now_ns
        self.frames += 1
        return jpeg.tobytes()

    def close(self) -> None:
        self.cap.release()
