"""Registries of plug-ins (devices, studies, pose sources), lazily imported, open to other
packages through entry points as python-can's ``can.interface`` group is.

A lab's own package adds a robot, a paper or a pose source without editing hil::

    [project.entry-points."hil.devices"]
    myrobot = "mylab.robot:MyRobot"           # device scheme -> Device class
    [project.entry-points."hil.studies"]
    my_paper = "mylab.paper:MyPaperStudy"     # study name -> Study class
    [project.entry-points."hil.pose_sources"]
    lidar = "mylab.lidar:LidarPoseSourceKind" # pose_source kind -> PoseSourceKind

Built-in names win over entry points of the same name (a plug-in cannot replace a driver by
accident). This module imports nothing of hil: drivers and vision may use it.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from typing import Any


class PluginError(LookupError):
    """An unknown name, or a plug-in that cannot be imported: one line naming both."""


class Registry:
    """Name → ``"package.module:Object"``, imported on first use."""

    def __init__(self, what: str, group: str, builtin: dict[str, str]) -> None:
        self.what, self.group = what, group
        self._targets = dict(builtin)
        self._loaded: dict[str, Any] = {}
        self._scanned = False

    def _scan(self) -> None:
        if self._scanned:
            return
        self._scanned = True
        for ep in entry_points(group=self.group):
            self._targets.setdefault(ep.name.lower() if self.group == "hil.devices"
                                     else ep.name, ep.value)

    def register(self, name: str, target: str) -> None:
        """Add (or replace) ``name``: ``target`` is ``"package.module:Object"``."""
        self._targets[name] = target
        self._loaded.pop(name, None)

    def names(self) -> list[str]:
        self._scan()
        return sorted(self._targets)

    def __contains__(self, name: object) -> bool:
        self._scan()
        return name in self._targets

    def load(self, name: str) -> Any:
        """The object registered as ``name``, imported now if it was not yet."""
        self._scan()
        if name in self._loaded:
            return self._loaded[name]
        target = self._targets.get(name)
        if target is None:
            raise PluginError(f"unknown {self.what} '{name}'; known: {', '.join(self.names())}")
        module_name, _, attr = target.partition(":")
        try:
            obj = getattr(importlib.import_module(module_name), attr)
        except (ImportError, AttributeError) as exc:
            raise PluginError(f"{self.what} '{name}' needs {target}: {exc}") from None
        self._loaded[name] = obj
        return obj
