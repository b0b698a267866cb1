"""Device drivers, each with its protocol-level fake beside it, opened by ``open_device(url)``."""

from drivers.factory import open_device, register_scheme

__all__ = ["open_device", "register_scheme"]
