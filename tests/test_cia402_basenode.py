"""canopen's own CiA 402 master (``BaseNode402``, which we did not write) drives our simulated
drive through enable, mode change, quick stop, re-enable, fault, fault reset and homing: the fake
passes as a standard drive, not only as our driver's mirror."""

from __future__ import annotations

import itertools

import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from drivers import cia402 as c
from drivers.scara_drive_sim import DriveBehaviour, DriveRack
from sim_backends.scara import ScaraPlant

_ids = itertools.count()


@pytest.fixture(params=[DriveBehaviour(),
                        DriveBehaviour(statusword_lag_syncs=2, switch_on_delay_s=0.05,
                                       mode_display_delay_s=0.005)],
                ids=["prompt", "lagging"])
def master(request):
    channel = f"basenode-{next(_ids)}"
    rack = DriveRack(channel, ScaraPlant(), [3], behaviour=request.param)
    net = canopen.Network()
    net.NOTIFIER_CYCLE = 0.05
    net.connect(channel=channel, interface="virtual")
    rack.start()
    node = BaseNode402(3, c.cia402_object_dictionary(3))
    net.add_node(node)
    # PDOs as a BaseNode402 user sets them up: controlword and mode on RPDO1 (asynchronous,
    # sent at once), statusword and mode display on TPDO1 (every SYNC)
    node.rpdo.read()
    node.tpdo.read()
    rpdo, tpdo = node.rpdo[1], node.tpdo[1]
    rpdo.clear()
    rpdo.add_variable(c.CONTROLWORD)
    rpdo.add_variable(c.MODES_OF_OPERATION)
    rpdo.cob_id, rpdo.trans_type, rpdo.enabled = 0x203, 255, True
    tpdo.clear()
    tpdo.add_variable(c.STATUSWORD)
    tpdo.add_variable(c.MODES_OF_OPERATION_DISPLAY)
    tpdo.cob_id, tpdo.trans_type, tpdo.enabled = 0x183, 1, True
    for p in (rpdo, tpdo):
        p.save()
    node.nmt.state = "PRE-OPERATIONAL"
    node.setup_402_state_machine(read_pdos=True)
    node.nmt.state = "OPERATIONAL"
    net.sync.start(0.005)
    try:
        yield node, rack.drive(3)
    finally:
        net.sync.stop()
        net.disconnect()
        rack.stop()


def test_basenode402_drives_the_simulated_drive(master):
    node, drive = master
    node.check_statusword()
    assert node.state == "SWITCH ON DISABLED"
    node.state = "OPERATION ENABLED"
    assert drive.state == "OPERATION ENABLED"
    node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
    assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"   # the setter only logs: read back
    assert drive.mode == c.CST
    node.state = "QUICK STOP ACTIVE"
    assert drive.state == "QUICK STOP ACTIVE"             # 0x605A = 6: stays
    node.state = "OPERATION ENABLED"                      # transition 16
    assert drive.state == "OPERATION ENABLED"
    drive.fault(0x2310)
    for _ in range(4):
        node.check_statusword()
    assert node.is_faulted()
    node.reset_from_fault()
    assert node.state == "OPERATION ENABLED" and drive.fault_code == 0
    assert node.homing(timeout=2)                         # method 35: on the current position
    assert node.op_mode == "HOMING"
    assert node.is_op_mode_supported("CYCLIC SYNCHRONOUS TORQUE")
    assert not node.is_op_mode_supported("PROFILED VELOCITY")


def test_basenode402_refused_mode_is_visible(master):
    node, drive = master
    node.TIMEOUT_SWITCH_OP_MODE = 0.5  # refused at once; the margin is for a loaded machine
    node.state = "OPERATION ENABLED"
    with pytest.raises(TypeError):
        node.op_mode = "PROFILED VELOCITY"                 # not in 0x6502
    assert node.op_mode == "NO MODE"
