"""A SIGKILL can cut a period's commit short (the kernel stops a write of several pages
between pages): the guardian ends such a recording after its last whole record, so the
standard MCAP reader opens it and keeps every earlier period."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from mcap.reader import make_reader

from hil.experiment import load_experiment
from hil.guardian import _END, repair_mcap
from hil.recorder import _provisional_end
from hil.runner import Runner, RunOptions


def _messages(path: Path) -> int:
    with path.open("rb") as fh:
        return sum(1 for _ in make_reader(fh).iter_messages())


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("rec")
    path = tmp / "follow.yaml"
    from tests.conftest import FOLLOW_YAML
    path.write_text(FOLLOW_YAML, encoding="utf-8")
    Runner(load_experiment(path), RunOptions(out=tmp / "o", progress=False)).run()
    return tmp / "o" / "C1-P" / "recording.mcap"


def test_the_guardians_end_is_the_recorders_provisional_end():
    assert _END == _provisional_end()


def test_a_whole_recording_is_left_alone(recording, tmp_path):
    copy = tmp_path / "r.mcap"
    shutil.copy(recording, copy)
    assert not repair_mcap(copy)
    assert copy.read_bytes() == recording.read_bytes()


@pytest.mark.parametrize("keep", [0.3, 0.55, 0.8, 0.97])
def test_a_recording_cut_mid_write_is_ended_after_its_last_whole_record(recording, tmp_path,
                                                                         keep):
    data = recording.read_bytes()
    data_end = data.rindex(_END[:13])  # where the messages end (the summary follows)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(data_end * keep)])  # a commit cut short: no end, a torn record
    with pytest.raises(Exception):  # noqa: B017 - whatever the reader raises on a torn file
        _messages(cut)
    assert repair_mcap(cut)
    n = _messages(cut)
    assert 0 < n < _messages(recording)
    assert not repair_mcap(cut)  # now whole
