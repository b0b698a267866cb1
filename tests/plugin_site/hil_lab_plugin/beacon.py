"""``pose_source: {kind: beacon, offset_m: ...}``: an ideal range beacon (the plants' x plus a
fixed offset), standing in for a lab's own positioning system."""

from __future__ import annotations

from typing import Any, Literal

from hil.interfaces import PoseSource
from hil.pose_sources import PoseContext, PoseSourceKind
from hil.schema import Field, Section


class BeaconConfig(Section):
    kind: Literal["beacon"] = Field(description="the lab's beacon")
    offset_m: float = Field(0.0, description="bias added to every reading [m]")


class BeaconSource(PoseSource):
    def __init__(self, world: Any, offset_m: float) -> None:
        self.world, self.offset_m = world, offset_m

    def read(self, t_s: float) -> dict[str, dict[str, float]]:
        return {n: {"x_m": p.truth()["x_m"] + self.offset_m, "beacon": 1.0}
                for n, p in self.world.plants.items()}


class BeaconKind(PoseSourceKind):
    name, Config = "beacon", BeaconConfig

    def build(self, config: Any, ctx: PoseContext) -> PoseSource:
        return BeaconSource(ctx.world, config.offset_m)
