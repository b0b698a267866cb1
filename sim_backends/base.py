"""The plant interface: a state stepped by dt under the last command."""

from __future__ import annotations

from abc import ABC, abstractmethod


class Plant(ABC):
    """A simulated physical system.

    Commands are set by the device (or its fake) through the plant's own typed setters; the
    simulation world calls ``step(dt_s)`` once per period, after every command of the period.
    """

    @abstractmethod
    def step(self, dt_s: float) -> None:
        """Advance the plant by ``dt_s`` seconds under its current command."""

    @abstractmethod
    def truth(self) -> dict[str, float]:
        """The true state as named quantities with units (``x_m``, ``theta_rad``, ``q1_rad`` …)."""


class World:
    """The simulated scene: named plants stepped together, plus scene objects for renderers."""

    def __init__(self) -> None:
        self.plants: dict[str, Plant] = {}
        self.t_s = 0.0

    def add(self, name: str, plant: Plant) -> Plant:
        self.plants[name] = plant
        return plant

    def step(self, dt_s: float) -> None:
        for plant in self.plants.values():
            plant.step(dt_s)
        self.t_s += dt_s
