"""Property-based tests (hypothesis) of what reads outside input: the experiment, lab, arena and
camera loaders, the e-puck frame parsers and the CAN side of the CiA 402 driver. Every input
either loads or raises the module's one-line error (``ConfigError`` for files, ``ValueError``
for e-puck frames); a CAN frame never raises out of the driver's listeners.

Each property prints how many examples it ran (``pytest -s`` shows them); ``derandomize`` keeps
the examples the same on every machine.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import can
import canopen
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers import cia402
from drivers import epuck_protocol as ep
from drivers.scara_canopen import _BusWatch
from hil.errors import ConfigError
from hil.experiment import load_experiment
from hil.lab import load_lab
from vision.arena import load_arena
from vision.camera_model import load_camera

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted(p.name for p in (ROOT / "experiments").glob("*.yaml"))
COUNTS: dict[str, int] = {}


def _settings(n: int) -> settings:
    return settings(max_examples=n, derandomize=True, database=None, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow,
                                           HealthCheck.function_scoped_fixture])


def _report(name: str, n: int) -> None:
    COUNTS[name] = n
    print(f"\nPROPERTY {name}: {n} examples")


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """A copy of experiments/ (``extends`` and file names resolve beside the file)."""
    out = tmp_path_factory.mktemp("fuzz") / "experiments"
    shutil.copytree(ROOT / "experiments", out)
    return out


# -- inputs ---------------------------------------------------------------------------------
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=12))
documents = st.recursive(scalars, lambda kids: st.one_of(
    st.lists(kids, max_size=4), st.dictionaries(st.text(max_size=10), kids, max_size=4)),
    max_leaves=20)


@st.composite
def mutated(draw, names: list[str]) -> tuple[str, str]:
    """A shipped file with a few lines deleted, duplicated, replaced or cut short."""
    name = draw(st.sampled_from(names))
    lines = (ROOT / "experiments" / name).read_text(encoding="utf-8").splitlines()
    for _ in range(draw(st.integers(1, 3))):
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["delete", "duplicate", "replace", "cut", "value"]))
        if op == "delete":
            del lines[i]
        elif op == "duplicate":
            lines.insert(i, lines[i])
        elif op == "replace":
            lines[i] = draw(st.text(max_size=30))
        elif op == "cut":
            lines[i] = lines[i][:draw(st.integers(0, len(lines[i])))]
        else:  # a key's value swapped for another YAML value
            key, sep, _ = lines[i].partition(":")
            if sep:
                value = yaml.safe_dump(draw(documents), default_flow_style=True,
                                       width=10**6).strip().replace("\n...", "")
                lines[i] = f"{key}: {value}"
    return name, "\n".join(lines) + "\n"


def _only_config_errors(load, path: Path, text: str) -> None:
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        load(path)
    except ConfigError as exc:
        assert "\n" not in str(exc), str(exc)


# -- files ----------------------------------------------------------------------------------
EXPERIMENTS = [n for n in SHIPPED if not n.startswith(("arena.", "camera.", "lab."))]


def test_experiment_loader(folder):
    n = 0

    @_settings(100)
    @given(mutated(EXPERIMENTS))
    def mutated_files(case):
        nonlocal n
        n += 1
        _only_config_errors(load_experiment, folder / f"fuzz_{case[0]}", case[1])

    @_settings(60)
    @given(st.one_of(st.text(max_size=200), documents.map(yaml.safe_dump)))
    def any_text(text):
        nonlocal n
        n += 1
        _only_config_errors(load_experiment, folder / "fuzz_any.yaml", text)

    mutated_files()
    any_text()
    _report("experiment loader", n)


def test_lab_loader(folder):
    robots = load_experiment(ROOT / "experiments" / "p1_formation.yaml").robots
    n = 0

    @_settings(100)
    @given(st.one_of(mutated(["lab.example.yaml"]),
                     documents.map(lambda d: ("lab", yaml.safe_dump(d)))))
    def prop(case):
        nonlocal n
        n += 1
        _only_config_errors(lambda p: load_lab(p, robots), folder / "fuzz_lab.yaml", case[1])

    prop()
    _report("lab loader", n)


def test_arena_and_camera_loaders(folder):
    n = 0

    @_settings(100)
    @given(st.one_of(mutated(["arena.example.yaml"]),
                     documents.map(lambda d: ("arena", yaml.safe_dump(d)))))
    def arena(case):
        nonlocal n
        n += 1
        _only_config_errors(lambda p: load_arena(p, require_table_frame=False),
                            folder / "fuzz_arena.yaml", case[1])

    @_settings(100)
    @given(st.one_of(mutated(["camera.example.yaml"]),
                     documents.map(lambda d: ("camera", yaml.safe_dump(d)))))
    def camera(case):
        nonlocal n
        n += 1
        _only_config_errors(load_camera, folder / "fuzz_camera.yaml", case[1])

    arena()
    _report("arena loader", n)
    before = n
    camera()
    _report("camera loader", n - before)


# -- e-puck frames --------------------------------------------------------------------------
def _value_error_only(fn, *args) -> None:
    try:
        fn(*args)
    except ValueError:
        pass


def test_epuck_frame_parsers():
    n = 0
    frames = st.one_of(st.binary(max_size=140),
                       st.sampled_from([ep.SENSOR_BYTES, ep.WIFI_SENSOR_BYTES,
                                        ep.WIFI_COMMAND_BYTES, ep.ACTUATOR_BYTES])
                       .flatmap(lambda k: st.binary(min_size=k, max_size=k)))
    replies = st.one_of(st.binary(max_size=60),
                        st.lists(st.integers(-10**6, 10**6), max_size=12).map(
                            lambda xs: ("q," + ",".join(map(str, xs)) + "\r\n").encode()),
                        st.text(max_size=40).map(lambda t: ("v," + t + "\r\n").encode(
                            "utf-8", "surrogatepass")))

    @_settings(400)
    @given(frames, replies, st.sampled_from(list("qnbeuvVaN")))
    def prop(frame, reply, letter):
        nonlocal n
        n += 1
        _value_error_only(ep.Sensors.decode, frame)
        _value_error_only(ep.WifiCommand.decode, frame)
        _value_error_only(ep.Actuators.decode, frame)
        _value_error_only(ep.parse_ascii_reply, reply, letter)
        _value_error_only(ep.parse_version, reply)
        assert len(ep.decode_int16s(frame)) == len(frame) // 2

    prop()
    _report("e-puck frame parsers", n)


# -- CAN ------------------------------------------------------------------------------------
def _network() -> tuple[canopen.Network, list[tuple[str, object]]]:
    """A network of one drive as the driver sets it up (its object dictionary, TPDO maps,
    heartbeat and EMCY callbacks), fed frame by frame without a bus."""
    net = canopen.Network()
    node = canopen.RemoteNode(1, cia402.cia402_object_dictionary(1))
    net.add_node(node)
    got: list[tuple[str, object]] = []
    node.nmt.add_heartbeat_callback(lambda state: got.append(("hb", state)))
    node.emcy.add_callback(lambda err: got.append(
        ("emcy", cia402.classify_emcy(err.code, err.register))))
    maps = ((node.tpdo[1], (cia402.STATUSWORD, cia402.POSITION_ACTUAL_VALUE), 0x181),
            (node.tpdo[2], (cia402.VELOCITY_ACTUAL_VALUE, cia402.DIGITAL_INPUTS), 0x281))
    for pdo, entries, cob in maps:
        pdo.clear()
        for index in entries:
            pdo.add_variable(index)
        pdo.cob_id, pdo.trans_type, pdo.enabled = cob, 1, True
        pdo.subscribe()
        pdo.add_callback(lambda m: got.append(("pdo", {int(v.index): int(v.raw) for v in m})))
    return net, got


def test_can_frames_never_raise_out_of_the_driver_listeners():
    net, got = _network()
    listener = canopen.network.MessageListener(net)
    problems: list[str] = []
    watch = _BusWatch(problems.append)
    n = 0
    ids = st.one_of(st.sampled_from([0x81, 0x181, 0x281, 0x701, 0x80, 0x000]),
                    st.integers(0, 0x7FF))

    @_settings(800)
    @given(ids, st.binary(max_size=8), st.booleans(), st.integers(0, 0x1FFFFFFF),
           st.integers(0, 0xFFFF), st.integers(0, 0xFF))
    def prop(can_id, data, error_frame, err_class, code, register):
        nonlocal n
        n += 1
        msg = can.Message(arbitration_id=err_class if error_frame else can_id, data=data,
                          is_extended_id=error_frame, is_error_frame=error_frame)
        listener.on_message_received(msg)  # canopen's own guard: logs a callback's exception
        watch.on_message_received(msg)
        kind = cia402.classify_emcy(code, register)
        assert isinstance(kind.kind, str) and kind.text

    prop()
    _report("CAN frames (PDO, EMCY, heartbeat, error frames)", n)
    assert any(k == "pdo" for k, _ in got) and any(k == "emcy" for k, _ in got)


# -- the CLI's numbers ----------------------------------------------------------------------
def test_fake_epuck_ports_and_counts_out_of_range_are_one_line(capsys):
    from hil.cli import main

    n = 0

    @_settings(60)
    @given(st.one_of(st.integers(max_value=-1), st.integers(min_value=65536)),
           st.integers(1, 3))
    def bad_port(port, count):
        nonlocal n
        n += 1
        assert main(["fake", "epuck", "--tcp", str(port), "--count", str(count)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "--tcp must be a port 1 to 65535" in err

    @_settings(40)
    @given(st.one_of(st.integers(max_value=0), st.integers(min_value=65)))
    def bad_count(count):
        nonlocal n
        n += 1
        assert main(["fake", "epuck", "--count", str(count)]) == 2
        assert "--count must be 1 to 64" in capsys.readouterr().err

    bad_port()
    bad_count()
    assert main(["fake", "epuck", "--tcp", "65535", "--count", "2"]) == 2
    _report("hil fake epuck --tcp/--count", n)
