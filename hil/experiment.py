"""The generic part of an experiment file; the study reads the rest (its ``sections``).

Generic keys: experiment, study, description, extends, period_s, duration_s, seed, pose_source,
sim, robots, bus. ``extends: base.yaml`` deep-merges this file over the base (mappings merge,
everything else replaces), keeping each value's own file and line for error messages.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.bus import BusEndpoints, free_port
from hil.config import Node, load_file
from hil.errors import ConfigError
from hil.studies import get_study, study_names
from hil.studies.base import RobotSpec, Study

GENERIC_KEYS = ("experiment", "study", "description", "extends", "period_s", "duration_s", "seed",
                "pose_source", "sim", "robots", "bus")
ROBOT_KEYS = ("role", "model", "initial", "sim_device")
LINK_KEYS = ("delay_s", "jitter_s", "drop", "update_s", "update_std_s")


@dataclass(frozen=True)
class LinkSpec:
    """How a bus link delivers samples: fixed delay [s], uniform jitter [s], drop probability,
    and update instants every ``N(update_s, update_std_s)`` seconds (0: every sample)."""

    delay_s: float = 0.0
    jitter_s: float = 0.0
    drop: float = 0.0
    update_s: float = 0.0
    update_std_s: float = 0.0


@dataclass
class Experiment:
    name: str
    study: Study
    path: Path
    doc: Node
    period_s: float
    duration_s: float
    seed: int
    robots: dict[str, RobotSpec]
    pose_source: Node
    sim_device: dict[str, str]
    links: dict[tuple[str, str], LinkSpec] = field(default_factory=dict)
    default_link: LinkSpec = field(default_factory=LinkSpec)
    description: str = ""

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s / self.period_s))

    def link(self, src: str, dst: str) -> LinkSpec:
        return self.links.get((src, dst), self.default_link)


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


def _link_spec(node: Node) -> LinkSpec:
    node.check_keys(LINK_KEYS)
    get = node.get
    delay = get("delay_s")
    jitter = get("jitter_s")
    drop = get("drop")
    update = get("update_s")
    update_std = get("update_std_s")
    if update_std is not None and update is None:
        raise update_std.error("update_std_s needs update_s (the mean time between updates)")
    return LinkSpec(delay_s=delay.as_float(min=0) if delay else 0.0,
                    jitter_s=jitter.as_float(min=0) if jitter else 0.0,
                    drop=drop.as_float(min=0, max=1) if drop else 0.0,
                    update_s=update.as_float(min=0) if update else 0.0,
                    update_std_s=update_std.as_float(min=0) if update_std else 0.0)


def load_experiment(path: str | Path) -> Experiment:
    """Read and validate an experiment file; every error is one line naming file:line:field."""
    p = Path(path)
    doc = _load_with_extends(p)
    study_node = doc["study"]
    name = study_node.as_str()
    if name not in study_names():
        raise study_node.error(f"unknown study '{name}'; known: {', '.join(study_names())}")
    study = get_study(name)
    doc.check_keys(set(GENERIC_KEYS) | set(study.sections),
                   required=("experiment", "study", "period_s", "duration_s", "robots"))
    period = doc["period_s"].as_float(positive=True)
    duration = doc["duration_s"].as_float(positive=True)
    if duration < period:
        raise doc["duration_s"].error(f"shorter than one period ({period:g} s)")
    seed_node = doc.get("seed")
    seed = seed_node.as_int(min=0) if seed_node else 0

    robots: dict[str, RobotSpec] = {}
    robots_node = doc["robots"]
    if not robots_node.is_map() or len(robots_node) == 0:
        raise robots_node.error("expected a mapping of robot names to their settings")
    for rname, rnode in robots_node.items():
        if not isinstance(rname, str) or not rname.isidentifier():
            raise rnode.error("robot names must be identifiers (letters, digits, _)")
        if not rnode.is_map():
            raise rnode.error("expected a mapping with role, model, initial")
        extra = {k: v.plain() for k, v in rnode.items() if k not in ROBOT_KEYS}
        initial_node = rnode["initial"]
        initial = {str(k): v.as_float() for k, v in initial_node.items()}
        robots[rname] = RobotSpec(name=rname, role=rnode["role"].as_str(),
                                  model=rnode["model"].as_str(), initial=initial, options=extra)

    sim_node = doc.get("sim")
    template = "diffdrive+sim://"
    if sim_node is not None:
        sim_node.check_keys(("device",))
        dev = sim_node.get("device")
        template = dev.as_str() if dev else template
    sim_device: dict[str, str] = {}
    for rname, rnode in robots_node.items():
        override = rnode.get("sim_device")
        tmpl = override.as_str() if override else template
        sim_device[rname] = tmpl.replace("{model}", robots[rname].model).replace("{name}", rname)

    links: dict[tuple[str, str], LinkSpec] = {}
    default_link = LinkSpec()
    bus_node = doc.get("bus")
    if bus_node is not None:
        bus_node.check_keys(("links",))
        links_node = bus_node.get("links")
        if links_node is not None:
            for key, lnode in links_node.items():
                if key == "default":
                    default_link = _link_spec(lnode)
                    continue
                src, sep, dst = str(key).partition("->")
                src, dst = src.strip(), dst.strip()
                if not sep or src not in robots or dst not in robots:
                    raise lnode.error("a link is named 'SRC->DST' with two robots of the file, "
                                      "or 'default'")
                links[(src, dst)] = _link_spec(lnode)

    pose_node = doc.get("pose_source", {"kind": "truth"})
    assert pose_node is not None
    if not pose_node.is_map():
        raise pose_node.error("expected a mapping with 'kind: truth|camera|device|odometry'")
    pose_node["kind"].as_str(("truth", "camera", "device", "odometry"))

    desc = doc.get("description")
    study.configure(doc, robots)
    return Experiment(name=doc["experiment"].as_str(), study=study, path=p, doc=doc,
                      period_s=period, duration_s=duration, seed=seed, robots=robots,
                      pose_source=pose_node, sim_device=sim_device, links=links,
                      default_link=default_link, description=desc.as_str() if desc else "")


def read_bus_endpoints(node: Node) -> BusEndpoints:
    """A lab file's ``bus``: where the run's session listens and connects, and Zenoh settings.

    ``bus: {listen: ["tcp/0.0.0.0:7447"], connect: [...], multicast_scouting: false,
    zenoh: {"transport/link/tls/root_ca_certificate": '"ca.pem"', ...}}`` — ``zenoh`` values are
    JSON5 text inserted as is (TLS, user/password, access control).
    """
    node.check_keys(("listen", "connect", "multicast_scouting", "zenoh"))
    listen = [n.as_str() for n in node["listen"]] if "listen" in node else []
    connect = [n.as_str() for n in node["connect"]] if "connect" in node else []
    if not listen:
        listen = [f"tcp/127.0.0.1:{free_port()}"]
    for item, n in zip(listen, node["listen"] if "listen" in node else [], strict=False):
        if item.rsplit(":", 1)[-1] == "0":
            raise n.error("give a fixed port: agents and the recorder connect to it")
    scouting = node["multicast_scouting"].as_bool() if "multicast_scouting" in node else False
    extra = {}
    if "zenoh" in node:
        for key, value in node["zenoh"].items():
            extra[str(key)] = value.as_str()
    return BusEndpoints(listen=listen, connect=connect, multicast_scouting=scouting,
                        extra_json5=extra)


def load_lab(path: str | Path, robots: Mapping[str, RobotSpec]) -> tuple[Node, dict[str, str]]:
    """Read a lab file: ``robots: {NAME: {device: STRING, ...}}``; return it and name → device."""
    doc = load_file(path)
    doc.check_keys(("robots", "camera", "arena", "bus", "description"), required=("robots",))
    devices: dict[str, str] = {}
    rnode = doc["robots"]
    for name, node in rnode.items():
        devices[str(name)] = node["device"].as_str()
    for name in robots:
        if name not in devices:
            raise ConfigError(f"no device for robot '{name}' of the experiment",
                              file=doc.file, line=rnode.line, field="robots")
    return doc, devices
