"""Camera sources behind one interface: a live capture (newest frame only), a video file or image
folder, and the synthetic renderer. Each yields ``Frame(image, t_s, index)``.

A live capture's ``t_s`` is the monotonic clock at the frame's arrival (V4L2 queues frames, so
the grab thread drains the driver and keeps only the newest); a file's ``t_s`` is its timestamp
in the file (or index / fps); a synthetic frame's ``t_s`` is the simulated time.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from hil.errors import CameraError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm"}


@dataclass(frozen=True)
class Frame:
    """One image (grey or BGR, uint8), its time [s] and its index in the source."""

    image: np.ndarray
    t_s: float
    index: int


class FrameSource(ABC):
    """A stream of frames; ``read()`` returns None at the end of a finite source."""

    name = "source"

    def open(self) -> None:  # noqa: B027 - optional hook
        """Acquire the device or file (optional)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release it (optional; safe to call twice)."""

    @abstractmethod
    def read(self) -> Frame | None:
        """The next frame, or None when the source is exhausted."""

    def __iter__(self) -> Iterator[Frame]:
        while (frame := self.read()) is not None:
            yield frame

    def __enter__(self) -> FrameSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class CaptureSource(FrameSource):
    """A live camera (``cv2.VideoCapture``) read by a thread that keeps only the newest frame."""

    def __init__(self, device: int | str, width: int | None = None, height: int | None = None,
                 fps: float | None = None, timeout_s: float = 2.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.device, self.width, self.height, self.fps = device, width, height, fps
        self.timeout_s = timeout_s
        self.clock = clock
        self.name = f"camera {device}"
        self._cap: cv2.VideoCapture | None = None
        self._thread: threading.Thread | None = None
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._returned = -1
        self._running = False
        self._count = 0

    def open(self) -> None:
        if self._cap is not None:
            return
        cap = cv2.VideoCapture(self.device)
        if not cap.isOpened():
            raise CameraError(self.name, "cannot open the camera")
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        if self.width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.width)
        if self.height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.height)
        if self.fps:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        self._cap = cap
        self._running = True
        self._thread = threading.Thread(target=self._grab_loop, name=f"grab-{self.device}",
                                        daemon=True)
        self._thread.start()

    def _grab_loop(self) -> None:
        cap = self._cap
        assert cap is not None
        while self._running:
            if not cap.grab():
                time.sleep(0.005)
                continue
            t = self.clock()  # stamp on arrival, before the decode
            ok, img = cap.retrieve()
            if not ok:
                continue
            with self._cond:
                self._latest = Frame(img, t, self._count)
                self._count += 1
                self._cond.notify_all()

    def read(self) -> Frame | None:
        if self._cap is None:
            self.open()
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            while self._latest is None or self._latest.index == self._returned:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise CameraError(self.name, f"no frame for {self.timeout_s:g} s")
                self._cond.wait(left)
            frame = self._latest
            self._returned = frame.index
            return frame

    def latest(self) -> Frame | None:
        """The newest frame without waiting (None before the first)."""
        with self._cond:
            return self._latest

    def close(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class VideoFileSource(FrameSource):
    """Frames of a video file, stamped with their position in the file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.name = str(path)
        self._cap: cv2.VideoCapture | None = None
        self._index = 0

    def open(self) -> None:
        if self._cap is None:
            if not self.path.exists():
                raise CameraError(self.name, "no such file")
            self._cap = cv2.VideoCapture(str(self.path))
            if not self._cap.isOpened():
                raise CameraError(self.name, "cannot decode this video")
            self._fps = self._cap.get(cv2.CAP_PROP_FPS) or 0.0

    def read(self) -> Frame | None:
        self.open()
        assert self._cap is not None
        ok, img = self._cap.read()
        if not ok:
            return None
        pos_ms = self._cap.get(cv2.CAP_PROP_POS_MSEC)
        t = self._index / self._fps if self._fps > 0 else pos_ms / 1000.0
        frame = Frame(img, float(t), self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFolderSource(FrameSource):
    """Image files (a folder, sorted by name, or an explicit list), stamped index / fps."""

    def __init__(self, paths: str | Path | list[Path], fps: float = 10.0) -> None:
        if isinstance(paths, list):
            self.paths = list(paths)
            self.name = f"{len(paths)} images"
        else:
            folder = Path(paths)
            self.name = str(folder)
            if folder.is_dir():
                self.paths = sorted(p for p in folder.iterdir()
                                    if p.suffix.lower() in IMAGE_SUFFIXES)
            else:
                self.paths = [folder]
        if not self.paths:
            raise CameraError(self.name, "no images (png, jpg, bmp, tif, pgm) found")
        self.fps = fps
        self._index = 0

    def read(self) -> Frame | None:
        if self._index >= len(self.paths):
            return None
        path = self.paths[self._index]
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CameraError(str(path), "cannot read this image")
        if img.ndim == 3 and img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
        frame = Frame(img, self._index / self.fps, self._index)
        self._index += 1
        return frame


class SyntheticSource(FrameSource):
    """Renders a frame on each ``read()`` from ``scene()`` → (t_s, poses) with a synthetic camera.

    ``scene`` returns None to end the stream.
    """

    def __init__(self, render: Callable[[dict[str, dict[str, float]]], np.ndarray],
                 scene: Callable[[], tuple[float, dict[str, dict[str, float]]] | None]) -> None:
        self._render, self._scene = render, scene
        self._index = 0
        self.name = "synthetic camera"

    def read(self) -> Frame | None:
        item = self._scene()
        if item is None:
            return None
        t_s, poses = item
        frame = Frame(self._render(poses), float(t_s), self._index)
        self._index += 1
        return frame


def open_source(spec: str, fps: float = 10.0) -> FrameSource:
    """A source from a command-line string: a camera index or /dev/video*, a video, an image or
    a folder of images."""
    if spec.isdigit():
        return CaptureSource(int(spec))
    if spec.startswith("/dev/video"):
        return CaptureSource(spec)
    path = Path(spec)
    if path.is_dir() or path.suffix.lower() in IMAGE_SUFFIXES:
        if not path.exists():
            raise CameraError(spec, "no such file or folder")
        return ImageFolderSource(path, fps=fps)
    return VideoFileSource(path)
