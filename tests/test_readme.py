"""The README's two commands: CI runs the test command verbatim; the main one names real files."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _commands() -> list[str]:
    text = (ROOT / "README.md").read_text()
    head = text.split("## What hil is")[0]
    return re.findall(r"```bash\n(.+?)\n```", head, flags=re.S)


def test_two_commands_at_the_top():
    main, tests = _commands()
    assert "hil run" in main and "--backend sim" in main
    assert "pytest" in tests


def test_ci_runs_the_readme_test_command_verbatim():
    _, tests = _commands()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert tests in ci


def test_main_command_names_existing_experiment_files():
    main, _ = _commands()
    for path in re.findall(r"experiments/\S+\.yaml", main):
        assert (ROOT / path).is_file(), path


def main_command_experiments() -> list[str]:
    """The experiment files the README's main command runs, in order."""
    main, _ = _commands()
    return re.findall(r"experiments/\S+\.yaml", main)
