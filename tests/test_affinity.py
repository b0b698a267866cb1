"""``hil run --cpu N``: the run's threads on one CPU while it runs, as before after it."""

from __future__ import annotations

import os
import threading

import pytest

from hil.affinity import pinned
from hil.cli import main
from hil.errors import HilError
from hil.experiment import load_experiment
from hil.runner import Runner, RunOptions

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")


def test_pinned_holds_every_thread_and_those_started_within_then_restores():
    before = os.sched_getaffinity(0)
    cpu = max(before)
    seen: dict[str, set[int]] = {}
    ready, leave = threading.Event(), threading.Event()

    def older() -> None:  # a thread that exists before the pin (a Zenoh runtime's)
        ready.set()
        leave.wait(10)
        seen["older"] = os.sched_getaffinity(0)

    t = threading.Thread(target=older)
    t.start()
    ready.wait(10)
    with pinned(cpu):
        seen["here"] = os.sched_getaffinity(0)
        later = threading.Thread(target=lambda: seen.setdefault("later",
                                                                os.sched_getaffinity(0)))
        later.start()
        later.join()
        leave.set()
        t.join()
    assert seen == {"here": {cpu}, "later": {cpu}, "older": {cpu}}
    assert os.sched_getaffinity(0) == before


def test_a_cpu_not_available_is_one_line_and_nothing_runs(follow_yaml, tmp_path, capsys):
    bad = max(os.sched_getaffinity(0)) + 1000
    with pytest.raises(HilError, match=f"--cpu {bad}: not a CPU this process may use"):
        with pinned(bad):
            pass
    out = tmp_path / "o"
    assert main(["run", str(follow_yaml()), "--out", str(out), "--cpu", str(bad)]) == 2
    assert f"--cpu {bad}: not a CPU" in capsys.readouterr().err
    assert not out.exists()  # refused before any result folder is made


def test_cpu_pins_one_process_so_not_with_several_jobs(follow_yaml, tmp_path, capsys):
    second = tmp_path / "second.yaml"
    second.write_text(follow_yaml().read_text().replace("experiment: ", "experiment: second_",
                                                        1), encoding="utf-8")
    assert main(["run", str(follow_yaml()), str(second), "--out", str(tmp_path / "o"),
                 "--jobs", "2", "--cpu", "0"]) == 2
    assert "takes --jobs 1" in capsys.readouterr().err


def test_a_pinned_run_gives_the_same_tables(follow_yaml, tmp_path):
    cpu = min(os.sched_getaffinity(0))
    tables = []
    for name, opt in (("free", None), ("pinned", cpu)):
        out = tmp_path / name
        summary = Runner(load_experiment(follow_yaml()),
                         RunOptions(out=out, progress=False, cpu=opt)).run()
        assert summary["status"] == "completed"
        folder = out / summary["runs"][0]["folder"]
        tables.append([(folder / f).read_bytes() for f in ("states.csv", "commands.csv")])
    assert tables[0] == tables[1]
    assert os.sched_getaffinity(0) != {cpu} or len(os.sched_getaffinity(0)) == 1
