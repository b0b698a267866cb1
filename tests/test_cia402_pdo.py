"""PDO payloads: ``PdoLayout`` packs and unpacks the bytes canopen's ``PdoMap`` does (CiA 301
7.2.2), and the simulated drive sends in a TPDO whatever object the master mapped into it, its
value read from the drive's dictionary, not only the objects our driver maps."""

from __future__ import annotations

import itertools

import canopen
import pytest

from drivers import cia402 as c
from drivers.scara_canopen import RPDO1_MAP, TPDO1_MAP, TPDO2_MAP
from drivers.scara_drive_sim import DriveRack
from sim_backends.scara import ScaraPlant

_ids = itertools.count()


def _pdo(kind: str, entries: tuple[int, ...]):
    node = canopen.RemoteNode(1, c.cia402_object_dictionary(1))
    pdo = (node.rpdo if kind == "rpdo" else node.tpdo)[1]
    pdo.clear()
    for index in entries:
        pdo.add_variable(index)
    return pdo


@pytest.mark.parametrize("kind, entries, values", [
    ("rpdo", RPDO1_MAP, (0x000F, -32767, -2**31)),
    ("rpdo", RPDO1_MAP, (0x0080, 32767, 2**31 - 1)),
    ("tpdo", TPDO1_MAP, (0x1637, -3, 123456)),
    ("tpdo", TPDO2_MAP, (-40000, c.DI_HOME_SWITCH | c.DI_POSITIVE_LIMIT_SWITCH)),
])
def test_layout_packs_and_unpacks_as_canopen(kind, entries, values):
    pdo = _pdo(kind, entries)
    for var, v in zip(pdo, values, strict=True):
        var.raw = v
    layout = c.PdoLayout.of(pdo)
    assert layout is not None
    assert layout.pack(values) == bytes(pdo.data)
    assert layout.unpack(bytes(pdo.data)) == dict(zip(entries, values, strict=True))


def test_a_bit_mapped_entry_is_left_to_canopen():
    pdo = _pdo("tpdo", (c.STATUSWORD,))
    pdo.add_variable(c.DIGITAL_INPUTS, 0, 8)     # the low byte of 0x60FD only
    assert c.PdoLayout.of(pdo) is None


def test_the_drive_sends_a_stored_object_mapped_into_its_tpdo():
    channel = f"pdo-test-{next(_ids)}"
    rack = DriveRack(channel, ScaraPlant(), [3])
    net = canopen.Network()
    net.connect(channel=channel, interface="virtual")
    rack.start()
    try:
        node = canopen.RemoteNode(3, c.cia402_object_dictionary(3))
        net.add_node(node)
        node.sdo.download(c.MAX_TORQUE, 0, (777).to_bytes(2, "little"))
        node.tpdo.read()
        tpdo = node.tpdo[1]
        tpdo.clear()
        tpdo.add_variable(c.STATUSWORD)
        tpdo.add_variable(c.MAX_TORQUE)               # a parameter, not a live value
        tpdo.cob_id, tpdo.trans_type, tpdo.enabled = 0x183, 1, True
        tpdo.save()
        node.nmt.state = "OPERATIONAL"
        tpdo.is_received = False
        net.sync.transmit()
        assert tpdo.wait_for_reception(2.0) is not None
        assert tpdo["Max torque"].raw == 777 == rack.drive(3).param(c.MAX_TORQUE)
        assert c.state_of(tpdo["Statusword"].raw) == "SWITCH ON DISABLED"
    finally:
        net.disconnect()
        rack.stop()
