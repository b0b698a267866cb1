"""The generic part of an experiment file (``Header``); the study's ``Config`` reads the rest.

Generic keys: experiment, study, description, extends, period_s, duration_s, seed, pose_source,
sim, robots, bus. ``extends: base.yaml`` deep-merges this file over the base (mappings merge,
everything else replaces), keeping each value's own file and line for error messages. The
whole file is validated once, the study's sections by the study's own model, typed.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from decimal import Decimal
from pathlib import Path
from typing import Any

from pydantic import ValidationInfo, create_model, field_validator

from hil.config import Node, load_file
from hil.errors import ConfigError
from hil.faults import FaultSection
from hil.pose_sources import PoseSpec, read_pose_source
from hil.safety import SafetySection
from hil.schema import Field, Section, parse
from hil.studies import get_study, study_names
from hil.studies.base import LinkSpec, RobotSpec, Setup, Study

MAX_TICKS = 10_000_000
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,99}$")


class LinkSection(Section):
    """``bus.links.<SRC->DST | default>``: how the bus delivers one robot's samples to another."""

    delay_s: float = Field(0.0, ge=0, description="fixed delay added to every sample [s]")
    jitter_s: float = Field(0.0, ge=0, description="uniform extra delay in [0, jitter_s] [s]")
    drop: float = Field(0.0, ge=0, le=1, description="probability that a sample is lost")
    update_s: float = Field(0.0, ge=0, description="mean time between updates the link lets "
                            "through, sample-and-hold between them (0: every sample) [s]")
    update_std_s: float = Field(0.0, ge=0, description="standard deviation of the time between "
                                "updates [s]")

    @field_validator("update_std_s")
    @classmethod
    def _needs_mean(cls, value: float, info: ValidationInfo) -> float:
        if value > 0 and not info.data.get("update_s"):
            raise ValueError("update_std_s needs update_s (the mean time between updates)")
        return value


class BusSection(Section):
    links: dict[str, LinkSection] = Field(default_factory=dict, description=(
        "per-link delivery, keyed 'SRC->DST' (two robots of the file) or 'default'"))


class SimSection(Section):
    device: str = Field("diffdrive+sim://", description=(
        "device string of every robot on the sim backend; {model} and {name} are replaced"))


class Header(Section):
    """The generic keys of every experiment file."""

    experiment: str = Field(description="the experiment's name: names the result folder and "
                            "the run's bus keys (letters, digits, '_', '-', '.')")
    study: str = Field(description="the paper module that reads the other sections")
    description: str = Field("", description="free text, printed with the results")
    extends: str | None = Field(None, description="a base experiment file this one is merged "
                                "over (mappings merge, everything else replaces)")
    period_s: float = Field(gt=0, description="control period of the loop [s]")
    duration_s: float = Field(gt=0, description="length of every run [s]")
    seed: int = Field(0, ge=0, description="seed of every random stream of the run")
    pose_source: dict[str, Any] = Field(
        default_factory=lambda: {"kind": "truth"},
        description="where robot states come from: {kind: truth|camera|device|odometry, ...}")
    sim: SimSection = Field(default_factory=SimSection, description="the simulated backend")
    robots: dict[str, Any] = Field(description="the robots, by name (see the study's robot keys)")
    bus: BusSection = Field(default_factory=BusSection, description="the Zenoh bus's links")
    safety: SafetySection = Field(default_factory=SafetySection, description=(
        "limits enforced between every agent and its device (a lab file may tighten them)"))
    faults: list[FaultSection] = Field(default_factory=list, description=(
        "faults injected into the fakes, the pose source, the agents and the bus (CI)"))

    @field_validator("experiment")
    @classmethod
    def _safe_name(cls, value: str) -> str:
        if not _SAFE_NAME.match(value) or ".." in value:
            raise ValueError(f"'{value}' is not a safe name: use letters, digits, '_', '-', '.' "
                             "(it names a folder and a Zenoh key)")
        return value

    @field_validator("duration_s")
    @classmethod
    def _whole_run(cls, value: float, info: ValidationInfo) -> float:
        period = info.data.get("period_s")
        if period is None:
            return value
        if value < period:
            raise ValueError(f"shorter than one period ({period:g} s)")
        ticks = Decimal(value) / Decimal(period)  # exact: 1e308 / 0.1 is no float
        if ticks > MAX_TICKS:
            raise ValueError(f"{value:g} s at period_s {period:g} s would give "
                             f"{float(ticks) if ticks < Decimal(1e300) else ticks:.3g} ticks "
                             f"(at most {MAX_TICKS:,})")
        return value

    @field_validator("robots")
    @classmethod
    def _robot_names(cls, value: dict[str, Any]) -> dict[str, Any]:
        if not value:
            raise ValueError("expected a mapping of robot names to their settings")
        for name in value:
            if not name.isidentifier():
                raise ValueError(f"robot name '{name}': names are identifiers (letters, "
                                 "digits, _)")
        return value


@dataclass
class Experiment:
    name: str
    study: Study[Any]
    path: Path
    doc: Node
    setup: Setup
    pose: PoseSpec
    sim_device: dict[str, str]
    description: str = ""
    safety: SafetySection = SafetySection()
    faults: list[FaultSection] = field(default_factory=list)

    # the generic values every part of the runner reads
    @property
    def period_s(self) -> float:
        return self.setup.period_s

    @property
    def duration_s(self) -> float:
        return self.setup.duration_s

    @property
    def seed(self) -> int:
        return self.setup.seed

    @property
    def robots(self) -> Mapping[str, RobotSpec]:
        return self.setup.robots

    @property
    def ticks(self) -> int:
        return self.setup.ticks

    def link(self, src: str, dst: str) -> LinkSpec:
        return self.setup.link(src, dst)


def _merge(base: Node, over: Node) -> Node:
    if not (base.is_map() and over.is_map()):
        return over
    children: dict[Any, Node] = dict(base.items())
    key_lines = dict(base._key_lines)
    for key, child in over.items():
        children[key] = _merge(children[key], child) if key in children else child
        key_lines[key] = over._key_lines.get(key, child.line)
    return Node({k: c.value for k, c in children.items()}, file=over.file, line=over.line,
                path=over.path, children=children, key_lines=key_lines)


def _paths_from_their_files(node: Node, top: Path) -> Node:
    """A relative path written in a base file (``extends``) names a file beside *that* file:
    such a string, when it names an existing file there and none beside ``top``, is made
    absolute, so an experiment extending another from elsewhere finds the base's files."""
    if node.is_map():
        children = {k: _paths_from_their_files(c, top) for k, c in node.items()}
        return Node({k: c.value for k, c in children.items()}, file=node.file, line=node.line,
                    path=node.path, children=children, key_lines=dict(node._key_lines))
    if node.is_list():
        items = [_paths_from_their_files(c, top) for c in node]
        return Node([c.value for c in items], file=node.file, line=node.line, path=node.path,
                    children=items)
    value = node.value
    if not isinstance(value, str) or not 0 < len(value) < 256 or "\n" in value or \
            Path(node.file).resolve() == top.resolve():
        return node
    rel = Path(value)
    beside = Path(node.file).parent / rel
    try:
        if rel.is_absolute() or (top.parent / rel).exists() or not beside.is_file():
            return node
    except OSError:  # not a name the file system takes: not a path
        return node
    return Node(str(beside.resolve()), file=node.file, line=node.line, path=node.path)


def _load_with_extends(path: Path, seen: tuple[Path, ...] = ()) -> Node:
    doc = load_file(path)
    if not doc.is_map():
        raise doc.error("an experiment file must be a mapping of keys")
    ext = doc.get("extends")
    if ext is None:
        return doc
    base_path = (path.parent / ext.as_str()).resolve()
    if base_path in seen or base_path == path.resolve():
        raise ext.error("circular 'extends'")
    if not base_path.exists():
        raise ext.error(f"base experiment '{ext.as_str()}' not found")
    return _merge(_load_with_extends(base_path, seen + (path.resolve(),)), doc)


def _file_model(study: type[Study[Any]]) -> type[Header]:
    """The whole file's model: the generic header, the study's robots and its sections."""
    robot: Any = study.Robot
    fields: dict[str, Any] = {
        "robots": (dict[str, robot], Field(description="the robots, by name"))}
    for name in study.sections():
        fields[name] = (Any, None)  # validated by the study's own Config, below
    model: type[Header] = create_model(f"{study.__name__}File", __base__=Header, **fields)
    return model


def _links(doc: Node, header: Header, robots: Mapping[str, RobotSpec]) -> tuple[
        dict[tuple[str, str], LinkSpec], LinkSpec]:
    links: dict[tuple[str, str], LinkSpec] = {}
    default = LinkSpec()
    for key, section in header.bus.links.items():
        spec = LinkSpec(**section.model_dump())
        if key == "default":
            default = spec
            continue
        src, sep, dst = str(key).partition("->")
        src, dst = src.strip(), dst.strip()
        if not sep or src not in robots or dst not in robots:
            raise doc["bus"]["links"][key].error(
                "a link is named 'SRC->DST' with two robots of the file, or 'default'")
        links[(src, dst)] = spec
    return links, default


def _faults(doc: Node, faults: list[FaultSection], robots: Mapping[str, RobotSpec]) -> list[
        FaultSection]:
    for i, f in enumerate(faults):
        if f.robot is not None and f.robot not in robots:
            raise doc.place(ConfigError(f"'{f.robot}' is not a robot of the file "
                                        f"({', '.join(robots)})", field=f"faults[{i}].robot"))
    return faults


def load_experiment(path: str | Path) -> Experiment:
    """Read and validate an experiment file; every error is one line naming file:line:field."""
    p = Path(path)
    doc = _paths_from_their_files(_load_with_extends(p), p)
    study_node = doc["study"]
    name = study_node.as_str()
    if name not in study_names():
        raise study_node.error(f"unknown study '{name}'; known: {', '.join(study_names())}")
    study = get_study(name)
    header = parse(doc, _file_model(type(study)))
    robots = {rname: RobotSpec(name=rname, role=r.role, model=r.model, initial=dict(r.initial))
              for rname, r in header.robots.items()}
    links, default_link = _links(doc, header, robots)
    setup = Setup(name=header.experiment, period_s=header.period_s,
                  duration_s=header.duration_s, seed=header.seed, robots=robots,
                  base_dir=p.parent, links=links, default_link=default_link)
    sim_device = {}
    for rname, r in header.robots.items():
        template = r.sim_device or header.sim.device
        sim_device[rname] = template.replace("{model}", r.model).replace("{name}", rname)
    pose_node = doc.get("pose_source", {"kind": "truth"})
    assert pose_node is not None
    pose = read_pose_source(pose_node)
    sections = doc.subset(type(study).sections())
    config = parse(sections, type(study).Config, context={"setup": setup})
    try:
        study.configure(config, setup)
    except ConfigError as exc:
        raise doc.place(exc) from None
    return Experiment(name=header.experiment, study=study, path=p, doc=doc, setup=setup,
                      pose=pose, sim_device=sim_device, safety=header.safety,
                      faults=_faults(doc, header.faults, robots),
                      description=header.description)
