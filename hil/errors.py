"""The one error type a user sees: a single line naming the file, line and field (or device)."""

from __future__ import annotations


class HilError(Exception):
    """A user-facing error. ``str()`` is one line; the CLI prints it without a traceback."""


class ConfigError(HilError):
    """Bad experiment, lab, arena or camera file: ``file:line: field: message``."""

    def __init__(self, message: str, *, file: str = "", line: int | None = None, field: str = ""):
        self.file, self.line, self.field, self.message = file, line, field, message
        where = file
        if line is not None:
            where = f"{where}:{line}" if where else f"line {line}"
        parts = [p for p in (where, field, message) if p]
        # one line whatever the input: a key or value with a line break is shown escaped
        super().__init__(": ".join(parts).replace("\r", "\\r").replace("\n", "\\n"))


class CameraError(HilError):
    """A camera, video or image source cannot give frames: names the source."""

    def __init__(self, device: str, message: str):
        self.device = device
        super().__init__(f"{device}: {message}")
