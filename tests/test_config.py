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
