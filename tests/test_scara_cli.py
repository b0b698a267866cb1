"""``hil arm status|reset|home|move-to`` and ``hil probe scara+…`` on the simulated drives."""

from __future__ import annotations

from hil.cli import main


def test_probe_reads_identity_state_and_errors(capsys):
    assert main(["probe", "scara+fake://?nodes=3,4", "--timeout", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "node 3: device type 0x00020192, vendor 0x000000AB, product 0x00000402" in out
    assert "SWITCH ON DISABLED (statusword 0x0240)" in out and "error register 0x00" in out


def test_arm_commands_on_a_lab_file(tmp_path, capsys):
    lab = tmp_path / "lab.yaml"
    lab.write_text('robots:\n  arm: {device: "scara+fake://?nodes=1,2"}\n'
                   '  cam: {device: "epuck+fake://"}\n')
    assert main(["arm", "status", str(lab)]) == 0
    assert main(["arm", "reset", str(lab)]) == 0
    assert "node 1: OPERATION ENABLED" in capsys.readouterr().out
    assert main(["arm", "home", str(lab), "--method", "37"]) == 0
    assert "node 2: homed" in capsys.readouterr().out
    assert main(["arm", "move-to", str(lab), "0.2", "-0.1"]) == 0
    assert "reached +0.2" in capsys.readouterr().out


def test_arm_needs_one_scara_robot(tmp_path, capsys):
    lab = tmp_path / "lab.yaml"
    lab.write_text('robots:\n  a: {device: "epuck+fake://"}\n')
    assert main(["arm", "status", str(lab)]) != 0
    assert "0 scara+ robots (none); name one with --robot" in capsys.readouterr().err


def test_probe_names_a_node_that_does_not_answer(capsys, monkeypatch):
    from drivers.scara_canopen import Cia402Card
    from drivers.scara_drive_sim import DriveRack
    from sim_backends.scara import ScaraPlant

    monkeypatch.setattr(Cia402Card, "SDO_TIMEOUT", 0.05)
    rack = DriveRack("probe-missing", ScaraPlant(), [1])          # node 9 is not on the bus
    rack.start()
    try:
        assert main(["probe", "scara+canopen://virtual/probe-missing?nodes=1,9",
                     "--timeout", "0.1"]) == 1
    finally:
        rack.stop()
    out = capsys.readouterr().out
    assert "node 9: no SDO answer" in out and "node 1: device type 0x00020192" in out
