"""Line-aware YAML: typed reads and unknown keys fail with one line naming file, line, field."""

import pytest

from hil.config import load_text
from hil.errors import ConfigError

DOC = "a: 1\nb:\n  c: [1, 2]\n  d: x\n  e: true\n"


def test_typed_reads():
    n = load_text(DOC, "f.yaml")
    assert n["a"].as_int() == 1
    assert n["b"]["c"].as_floats(2) == [1.0, 2.0]
    assert n["b"]["e"].as_bool() is True
    assert n.get("zz") is None
    assert bool(n["a"]) and bool(load_text("x: 0")["x"])  # present nodes are truthy


@pytest.mark.parametrize("read, expected", [
    (lambda n: n["b"]["d"].as_float(), "f.yaml:4: b.d: expected a number, got a string ('x')"),
    (lambda n: n["zz"], "f.yaml:1: zz: missing required field"),
    (lambda n: n["b"].check_keys({"c", "d"}), "f.yaml:5: b.e: unknown key"),
    (lambda n: n["b"]["c"].as_floats(3), "f.yaml:3: b.c: expected 3 numbers, got 2"),
    (lambda n: n["a"].as_float(min=2), "f.yaml:1: a: must be >= 2, got 1"),
    (lambda n: n["b"]["e"].as_float(), "f.yaml:5: b.e: expected a number, got a boolean (True)"),
])
def test_errors_are_one_line_with_location(read, expected):
    with pytest.raises(ConfigError) as info:
        read(load_text(DOC, "f.yaml"))
    assert str(info.value) == expected
    assert "\n" not in str(info.value)


def test_unknown_key_suggests_the_nearest():
    with pytest.raises(ConfigError, match=r"did you mean 'period_s'"):
        load_text("periods: 1\n", "g.yaml").check_keys({"period_s"})


def test_syntax_and_duplicate_keys():
    with pytest.raises(ConfigError, match=r"^g.yaml:2: YAML syntax"):
        load_text("a: [1\nb: 2", "g.yaml")
    with pytest.raises(ConfigError, match=r"^g.yaml:2: a: duplicate key"):
        load_text("a: 1\na: 2\n", "g.yaml")
    with pytest.raises(ConfigError, match="empty"):
        load_text("", "g.yaml")


def test_no_python_objects():
    with pytest.raises(ConfigError):
        load_text("a: !!python/object:os.system {}\n", "h.yaml")


def test_unknown_key_of_a_block_mapping_is_reported_at_the_key():
    doc = load_text("controllers:\n  PID:\n    k_1_s: 3\n", "c.yaml")
    with pytest.raises(ConfigError) as info:
        doc["controllers"].check_keys({"CA"})
    assert str(info.value) == "c.yaml:2: controllers.PID: unknown key"


def _alias_bomb(levels: int = 10, width: int = 9) -> str:
    """The billion-laughs document: 9 ** 10 strings from a few hundred bytes."""
    lines = ["a0: &a0 [" + ", ".join(['"lol"'] * width) + "]"]
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


def test_an_alias_bomb_is_refused_in_well_under_a_second(tmp_path):
    import time

    from hil.config import MAX_ALIAS_NODES, load_file

    path = tmp_path / "bomb.yaml"
    path.write_text(_alias_bomb() + "# padding\n" * 800)  # about the 8.9 KB
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as err:
        load_file(path)
    assert time.perf_counter() - t0 < 0.5
    assert str(err.value) == f"{path}:1: YAML aliases expand to more than {MAX_ALIAS_NODES} nodes"
    # a few aliases are fine
    doc = load_text("base: &b {x_m: 1.0}\nrobots: [*b, *b]\nmore: {<<: *b, y_m: 2}\n")
    assert doc["robots"].plain() == [{"x_m": 1.0}, {"x_m": 1.0}]
    assert doc["more"].plain() == {"x_m": 1.0, "y_m": 2}


@pytest.mark.parametrize("text, message", [
    ("a: &a [*a]\n", "<string>:1: a YAML alias refers to a node that contains it"),
    ("[" * 150 + "]" * 150, "<string>:1: nested deeper than 100 levels"),
    ("[" * 3000 + "]" * 3000, "<string>: nested deeper than 100 levels"),
    ("a: 2001-02-30\n", "<string>:1: a: cannot read '2001-02-30': day is out of range for month"),
    ("a: !!binary aGk=\n", "<string>:1: a: tag tag:yaml.org,2002:binary is not allowed: "
                           "plain data only"),
    ("a: \x00\n", "<string>: YAML: unacceptable character #x0000: special characters are not "
                  "allowed"),
])
def test_hostile_yaml_is_one_line(text, message):
    with pytest.raises(ConfigError) as err:
        load_text(text)
    assert str(err.value) == message


def test_big_files_are_refused_before_parsing(tmp_path):
    from hil.config import MAX_FILE_BYTES, load_file

    path = tmp_path / "big.yaml"
    path.write_text("a: 1\n" + "#" * MAX_FILE_BYTES + "\n")
    with pytest.raises(ConfigError) as err:
        load_file(path)
    assert str(err.value).startswith(f"{path}: the file is ")
    assert str(err.value).endswith(f"files above {MAX_FILE_BYTES} bytes (1 MiB) are refused")
    with pytest.raises(ConfigError, match="the file is"):
        load_text("#" * (MAX_FILE_BYTES + 1))
    with pytest.raises(ConfigError, match="the file is"):
        load_file("/dev/zero")  # no size to trust: the read is bounded
