"""The README's mutation table stays in step with the mutation tests, without running them.

Every mutation in tests/test_mutations_p*.py (each key of a ``*MUTATIONS`` dict, each test
function that applies one mutation) has exactly one row, no row names a mutation that is gone,
and each row's check column names what its test asserts (a dict entry's expected check(s), the
strings a standalone test looks for in the failed checks). The mutation files are read with
``ast`` and their dicts' expected checks taken from the imported module: nothing is run.
"""

from __future__ import annotations

import ast
import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SECTION = "## Checks that can fail: mutations and negative controls"
FILES = sorted(p.name for p in (ROOT / "tests").glob("test_mutations_p*.py"))
#: test functions in the mutation files that apply no mutation (the unmutated controls are
#: recognised by "unmutated" in their names)
NOT_MUTATIONS = {"test_in_process_loop_is_the_runner"}
ID = re.compile(r'`(test_mutations_p\d\.py)::(\w+)(?:\["([^"`]+)"\])?`')


def _section() -> str:
    text = (ROOT / "README.md").read_text()
    assert text.count(SECTION) == 1, f"README.md needs one section {SECTION!r}"
    body = text.split(SECTION, 1)[1]
    return re.split(r"^## ", body, maxsplit=1, flags=re.M)[0]


def _table(heading: str) -> list[list[str]]:
    """The rows (cells, ``\\|`` unescaped) of the first table under ``### heading``."""
    body = _section()
    assert f"### {heading}\n" in body, f"no '### {heading}' in the README's section"
    rows: list[list[str]] = []
    for line in body.split(f"### {heading}\n", 1)[1].splitlines():
        if rows and not line.startswith("|"):
            break
        if line.startswith("|"):
            cells = [c.strip().replace("\\|", "|")
                     for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
            rows.append(cells)
    assert len(rows) > 2, f"no table under '### {heading}'"
    header, rule, *data = rows
    assert all(set(c) <= set("-:") for c in rule), rule
    assert all(len(r) == len(header) for r in data), [r for r in data if len(r) != len(header)]
    return [header, *data]


def _mutation_rows() -> dict[tuple[str, str, str | None], list[str]]:
    """(file, test or dict name, key or None) → the row's cells, from the README."""
    header, *data = _table("Mutations")
    assert header[0] == "paper" and header[-1] == "test", header
    rows: dict[tuple[str, str, str | None], list[str]] = {}
    for cells in data:
        ids = ID.findall(cells[-1])
        assert len(ids) == 1, f"row's test cell must name one test or key: {cells[-1]!r}"
        file, name, key = ids[0]
        ref = (file, name, key or None)
        assert ref not in rows, f"two rows for {ref}"
        assert cells[0] == f"P{file[len('test_mutations_p')]}", (cells[0], file)
        assert all(cells[1:-1]), f"empty cell in the row of {ref}"
        rows[ref] = cells
    return rows


def _parametrized_over(fn: ast.FunctionDef) -> str | None:
    """The ``*MUTATIONS`` dict a test is parametrized over (``list(X_MUTATIONS)``), if any."""
    for dec in fn.decorator_list:
        for node in ast.walk(dec):
            if isinstance(node, ast.Name) and node.id.endswith("MUTATIONS"):
                return node.id
    return None


def _looked_for(fn: ast.FunctionDef, module: object) -> list[str]:
    """The strings a test looks for with ``"..." in c`` (a literal or a module constant)."""
    out = []
    for node in ast.walk(fn):
        if isinstance(node, ast.Compare) and isinstance(node.ops[0], ast.In):
            left = node.left
            if isinstance(left, ast.Constant) and isinstance(left.value, str):
                out.append(left.value)
            elif isinstance(left, ast.Name) and isinstance(getattr(module, left.id, None), str):
                out.append(getattr(module, left.id))
    return out


def _source_mutations() -> dict[tuple[str, str, str | None], tuple[str, ...]]:
    """Every mutation in the test files → the check substrings its test asserts."""
    found: dict[tuple[str, str, str | None], tuple[str, ...]] = {}
    for file in FILES:
        tree = ast.parse((ROOT / "tests" / file).read_text())
        module = importlib.import_module(f"tests.{file[:-3]}")
        for node in tree.body:
            target, value = ((node.targets[0], node.value) if isinstance(node, ast.Assign)
                             and len(node.targets) == 1 else (node.target, node.value)
                             if isinstance(node, ast.AnnAssign) else (None, None))
            if isinstance(target, ast.Name) and target.id.endswith("MUTATIONS") \
                    and isinstance(value, ast.Dict):
                table = getattr(module, target.id)
                for key, value in table.items():
                    want = value[-1]
                    found[(file, target.id, key)] = (want,) if isinstance(want, str) \
                        else tuple(want)
            elif isinstance(node, ast.FunctionDef) and node.name.startswith("test_") \
                    and "unmutated" not in node.name and node.name not in NOT_MUTATIONS \
                    and _parametrized_over(node) is None:
                found[(file, node.name, None)] = tuple(_looked_for(node, module))
    return found


def test_the_section_sits_in_the_readme():
    assert FILES == [f"test_mutations_p{i}.py" for i in (1, 2, 4, 5)], FILES
    assert _table("Negative controls")


def test_every_mutation_has_a_row_and_every_row_a_mutation():
    rows, source = set(_mutation_rows()), set(_source_mutations())
    missing = sorted(source - rows, key=str)
    gone = sorted(rows - source, key=str)
    assert not missing and not gone, (
        f"mutations without a README row (or add to NOT_MUTATIONS): {missing}; "
        f"README rows naming no mutation in the tests: {gone}")


def test_each_row_names_the_checks_its_test_asserts():
    rows = _mutation_rows()
    wrong = {}
    for ref, wants in _source_mutations().items():
        text = " ".join(rows[ref][1:-1]) if ref in rows else ""
        absent = [w for w in wants if w not in text]
        if ref in rows and absent:
            wrong[ref] = absent
    assert not wrong, f"rows that do not name what their test asserts: {wrong}"


@pytest.mark.parametrize("paper, controls", [
    ("P1", {"NFC_eq21": "p1_formation.yaml", "ANFFC_fixed": "p1_formation.yaml"}),
    ("P2", {"uncoupled": "p2_three_robots.yaml"}),
    ("P4", {"no_velocity_fis": "p4_formation_linear.yaml",
            "heuristic": "p4_leader_selection.yaml"}),
    ("P5", {"no_switch": "p5_containment.yaml"}),
])
def test_negative_controls_are_listed_and_exist(paper, controls):
    _, *data = _table("Negative controls")
    named = {re.match(r"`(\w+)`", cells[1]).group(1) for cells in data  # type: ignore[union-attr]
             if cells[0] == paper and re.match(r"`(\w+)`", cells[1])}
    for control, file in controls.items():
        assert control in named, f"{paper}'s negative control {control} has no row"
        assert control in (ROOT / "experiments" / file).read_text(), (control, file)
