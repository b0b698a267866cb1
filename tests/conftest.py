"""Shared fixtures: a minimal study for runner tests, and experiment files written to tmp_path."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.studies import register_study

register_study("follow_fixture", "tests.study_fixture:FollowStudy")

FOLLOW_YAML = """\
experiment: follow
study: follow_fixture
period_s: 0.1
duration_s: 2.0
seed: 3
robots:
  L: {role: leader, model: p1_paper, initial: {x_m: 0.2}}
  F: {role: follower, model: p1_paper, initial: {x_m: 0.0}}
follow: {gain: 20}
"""


@pytest.fixture
def follow_yaml(tmp_path: Path):
    def write(extra: str = "", text: str = FOLLOW_YAML) -> Path:
        path = tmp_path / "follow.yaml"
        path.write_text(text + extra, encoding="utf-8")
        return path
    return write
