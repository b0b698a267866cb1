"""Studies: one package per paper, turning an experiment file into agents, plants and metrics.

A new paper is one new package here (copy ``example/``) plus its YAML under ``experiments/``,
or a package of its own registered through the ``hil.studies`` entry point; the runner is
generic.
"""

from __future__ import annotations

from typing import Any

from hil.errors import HilError
from hil.plugins import PluginError, Registry
from hil.studies.base import Study

STUDIES = Registry("study", "hil.studies", {
    "p1_formation": "hil.studies.p1_formation.study:P1Formation",
    "p2_consensus": "hil.studies.p2_consensus:P2Consensus",
    "p3_scara": "hil.studies.p3_scara.study:P3Scara",
    "p4_leader_selection": "hil.studies.p4_leader_selection:P4LeaderSelection",
    "p4_formation": "hil.studies.p4_formation:P4Formation",
    "p5_containment": "hil.studies.p5_containment.study:P5Containment",
    "example_follow": "hil.studies.example:ExampleFollow",
})


def register_study(name: str, target: str) -> None:
    """Add a study: ``target`` is ``"package.module:Class"`` (imported when first used)."""
    STUDIES.register(name, target)


def study_names() -> list[str]:
    return STUDIES.names()


def get_study(name: str) -> Study[Any]:
    """A fresh instance of the study registered as ``name``."""
    try:
        cls = STUDIES.load(name)
    except PluginError as exc:
        raise HilError(str(exc)) from None
    if not (isinstance(cls, type) and issubclass(cls, Study)):
        raise HilError(f"study '{name}' is {cls!r}, not a hil.studies.base.Study")
    study: Study[Any] = cls()
    return study
