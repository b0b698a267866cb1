"""Studies: one module per paper, turning an experiment file into agents, plants and metrics.

A new paper is one new module here plus its YAML under ``experiments/``; the runner is generic.
"""

from __future__ import annotations

import importlib

from hil.studies.base import Study

_REGISTRY: dict[str, str] = {
    "p1_formation": "hil.studies.p1_formation:P1Formation",
    "p2_consensus": "hil.studies.p2_consensus:P2Consensus",
    "p3_scara": "hil.studies.p3_scara:P3Scara",
    "p4_leader_selection": "hil.studies.p4_leader_selection:P4LeaderSelection",
    "p4_formation": "hil.studies.p4_formation:P4Formation",
    "p5_containment": "hil.studies.p5_containment:P5Containment",
    "example_follow": "hil.studies.example:ExampleFollow",
}


def register_study(name: str, target: str) -> None:
    """Add a study: ``target`` is ``"package.module:Class"`` (imported when first used)."""
    _REGISTRY[name] = target


def study_names() -> list[str]:
    return sorted(_REGISTRY)


def get_study(name: str) -> Study:
    target = _REGISTRY[name]
    module_name, _, cls_name = target.partition(":")
    cls = getattr(importlib.import_module(module_name), cls_name)
    study: Study = cls()
    return study
