"""Lab files: each robot's device string, and the bus endpoints the lab runs on."""

from __future__ import annotations

import pytest

from hil.errors import ConfigError, HilError
from hil.experiment import load_experiment
from hil.lab import load_lab
from hil.runner import Runner, RunOptions


def _lab(tmp_path, text):
    path = tmp_path / "lab.yaml"
    path.write_text(text)
    return path


def test_devices_and_bus(follow_yaml, tmp_path):
    exp = load_experiment(follow_yaml())
    lab = _lab(tmp_path, "robots:\n  L: {device: 'epuck:///dev/rfcomm0'}\n"
                         "  F: {device: 'epuck+tcp://127.0.0.1:1000'}\n"
                         "bus:\n  listen: ['tcp/127.0.0.1:7500']\n"
                         "  zenoh: {'transport/link/tx/lease': '2000'}\n")
    loaded = load_lab(lab, exp.robots)
    assert loaded.devices == {"L": "epuck:///dev/rfcomm0", "F": "epuck+tcp://127.0.0.1:1000"}
    ep = loaded.endpoints()
    assert ep is not None
    assert ep.listen == ["tcp/127.0.0.1:7500"] and not ep.multicast_scouting
    assert ep.extra_json5 == {"transport/link/tx/lease": "2000"}


@pytest.mark.parametrize("text, expected", [
    ("robots:\n  L: {device: 'epuck:///dev/rfcomm0'}\n",
     r"lab.yaml:2: robots: no device for robot 'F'"),
    ("robots:\n  L: {device: 1}\n  F: {device: x}\n",
     r"lab.yaml:2: robots.L.device: expected a string"),
    ("robots: {L: {device: a}, F: {device: b}}\nbus: {listen: ['tcp/127.0.0.1:0']}\n",
     r"lab.yaml:2: bus.listen: 'tcp/127.0.0.1:0': give a fixed port"),
    ("robots: {L: {device: a}, F: {device: b}}\ncamra: x\n", r"lab.yaml:2: camra: unknown key"),
])
def test_lab_errors(follow_yaml, tmp_path, text, expected):
    exp = load_experiment(follow_yaml())
    with pytest.raises(ConfigError, match=expected):
        load_lab(_lab(tmp_path, text), exp.robots)


def test_hardware_needs_a_lab_file(follow_yaml, tmp_path):
    with pytest.raises(HilError, match="--lab"):
        Runner(load_experiment(follow_yaml()), RunOptions(backend="hardware", out=tmp_path))
