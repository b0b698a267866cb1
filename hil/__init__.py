"""hil: a hardware-in-the-loop bridge and experiment runner for multi-robot control labs."""

__version__ = "0.1.0"
