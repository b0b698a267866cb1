"""P3 feed-forward: the 4-10-2 network learns inverse dynamics; .npz round trip; the CLI."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.control.feedforward import FeedForwardNet, train
from hil.control.scara import SineReference
from sim_backends.scara import ScaraPlant


def _inverse_dynamics_samples(n: int = 600) -> tuple[np.ndarray, np.ndarray]:
    """Samples along the paper's reference, with the torque the plant needs there."""
    plant = ScaraPlant()
    t = np.linspace(0.0, 30.0, n)
    qd, dqd, ddqd = SineReference().at(t)
    x = np.column_stack([qd[0], dqd[0], qd[1], dqd[1]])
    y = np.array([plant.inverse_dynamics_nm(qd[:, i], dqd[:, i], ddqd[:, i]) for i in range(n)])
    return x, y


def test_network_identifies_the_inverse_dynamics_along_the_reference():
    x, y = _inverse_dynamics_samples()
    net = train(x, y, seed=0)
    assert net.w.shape == (10, 4) and net.v.shape == (2, 10)
    assert net.rms_error_nm is not None
    # Coulomb friction makes the target a steep step at velocity reversals; still < 3 % of range
    span = np.ptp(y, axis=0)
    assert (net.rms_error_nm < 0.03 * span).all()
    assert net(x[5]).shape == (2,)
    assert net(x).shape == y.shape


def test_training_is_deterministic_from_its_seed(tmp_path: Path):
    """Same run folder and seed → the same file, from separate ``hil`` processes.

    (Checked across processes: within one process that has just run OpenCV work, we saw the
    first LM run land elsewhere, an ulp-level difference amplified by the optimiser.)
    """
    _fake_run(tmp_path / "run", n=300)
    outs = []
    for name in ("a.npz", "b.npz"):
        out = tmp_path / name
        subprocess.run([sys.executable, "-m", "hil.cli", "train-feedforward",
                        str(tmp_path / "run"), "-o", str(out), "--seed", "1",
                        "--max-nfev", "50"], check=True, capture_output=True)
        outs.append(FeedForwardNet.load(out))
    assert np.array_equal(outs[0].w, outs[1].w) and np.array_equal(outs[0].v, outs[1].v)


def test_npz_round_trip(tmp_path: Path):
    x, y = _inverse_dynamics_samples(200)
    net = train(x, y, max_nfev=30)
    path = tmp_path / "ff.npz"
    net.save(path)
    back = FeedForwardNet.load(path)
    assert np.allclose(back(x), net(x))
    assert back.rms_error_nm == pytest.approx(net.rms_error_nm)


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        train(np.zeros((100, 3)), np.zeros((100, 2)))
    with pytest.raises(ValueError, match="too few"):
        train(np.zeros((10, 4)), np.zeros((10, 2)))


def _write(path: Path, rows: list[dict[str, float | str]]) -> None:
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _fake_run(folder: Path, n: int = 400, dt: float = 0.05) -> None:
    x, y = _inverse_dynamics_samples(n)
    folder.mkdir(parents=True)
    states, cmds = [], []
    for k in range(n):
        t = k * dt
        states.append({"t": t, "robot": "arm", "tick": k, "q1_rad": x[k, 0],
                       "dq1_rad_s": x[k, 1], "q2_rad": x[k, 2], "dq2_rad_s": x[k, 3]})
        cmds.append({"t": t, "robot": "arm", "tick": k, "tau1_nm": 0.0, "tau2_nm": 0.0,
                     "applied_tau1_nm": y[k, 0], "applied_tau2_nm": y[k, 1]})
    _write(folder / "states.csv", states)
    _write(folder / "commands.csv", cmds)


def test_cli_trains_from_a_result_folder(tmp_path: Path, capsys):
    _fake_run(tmp_path / "out" / "paper-PD")
    (tmp_path / "out" / "paper-FLC").mkdir()
    out = tmp_path / "ff.npz"
    assert main(["train-feedforward", str(tmp_path / "out"), "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "identification error RMS" in text and "joint 2" in text
    net = FeedForwardNet.load(out)
    assert net.hidden == 10


def test_cli_names_a_missing_column(tmp_path: Path, capsys):
    run = tmp_path / "r"
    _fake_run(run)
    rows = list(csv.DictReader((run / "states.csv").open()))
    for r in rows:
        del r["dq2_rad_s"]
    _write(run / "states.csv", rows)
    assert main(["train-feedforward", str(run), "-o", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "states.csv: column 'dq2_rad_s' missing" in err


def test_cli_rejects_a_folder_without_a_pd_run(tmp_path: Path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["train-feedforward", str(tmp_path / "empty"), "-o", str(tmp_path / "x")]) == 2
    assert "expected one '*-PD'" in capsys.readouterr().err
