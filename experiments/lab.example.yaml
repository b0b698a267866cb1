# Lab file: which real device each robot of an experiment is. Used as
#   hil run experiments/p1_formation.yaml --backend hardware --lab experiments/lab.example.yaml
# Copy it (e.g. to lab.yaml), edit the device strings, and check each robot first with
#   hil probe /dev/rfcomm0
#
# Device strings (see drivers/epuck.py for every option):
#   epuck:///dev/rfcommN                 Bluetooth serial. Bind once per robot (as root):
#                                          e-puck1: rfcomm bind N <MAC> 1   (RFCOMM channel 1, PIN = the
#                                                   4 digits of its name e-puck_NNNN)
#                                          e-puck2: rfcomm bind N <MAC> 2   (channel 2 = "UART" to the main
#                                                   processor; channel 1 is the programmer; PIN 0000)
#                                        or in /etc/bluetooth/rfcomm.conf:
#                                          rfcomm0 { bind yes; device 10:00:E8:AD:77:2F; channel 1; }
#   epuck:///dev/ttyACM0                 e-puck2 over USB (selector 8)
#   epuck+wifi://192.168.1.20            e-puck2 over WiFi, TCP port 1000 (selector 15)
#   epuck+tcp://HOST:PORT                a TCP-to-serial bridge
# Selector positions on the e-puck2: 3 = Bluetooth, 8 = USB, 15 = WiFi. The e-puck1 runs the
# sercom ("advanced sercom") program on the selector position its firmware was built for.
# Useful query keys: ?model=epuck1|epuck2 (default: detected from the version answer),
# ?protocol=binary|ascii|packet (default binary on e-puck1, packet on e-puck2),
# ?timeout_s=0.25 (read timeout; Bluetooth latency is 20-40 ms), ?reconnect_timeout_s=5.
#
# marker_id: the ArUco marker on the robot's top plate, used by the camera pose source.
#
# pose_source: where robot states come from in this lab; it replaces the experiment's 'truth'
# on hardware, so the same experiment file runs unchanged. odometry: dead reckoning from the
# e-pucks' step counters (no camera needed); camera: the ArUco tracker on this lab's camera and
# arena below, e.g. {kind: camera, arena: calibration/arena.yaml}.
pose_source: {kind: odometry}

# safety: this lab's limits (each may only tighten the experiment's), e.g. the table's edges.
safety: {geofence_m: [-0.2, -0.2, 1.4, 1.4], max_wheel_speed_rad_s: 6.0}

robots:
  F1:
    device: "epuck:///dev/rfcomm0"
    marker_id: 1
  F2:
    device: "epuck:///dev/rfcomm1"
    marker_id: 2
  F3:
    device: "epuck:///dev/rfcomm2"
    marker_id: 3
  L:
    device: "epuck:///dev/rfcomm3?model=epuck2"
    marker_id: 4

# Optional: this lab's camera and table (used by `pose_source: {kind: camera}`; paths are
# relative to this file). camera: a calibration file (hil calibrate intrinsics), or a map with
# the capture device (index or /dev/videoN) and resolution. arena: the table frame
# (hil calibrate arena).
camera: {file: calibration/camera.yaml, device: 0, resolution: [1280, 720]}
arena: calibration/arena.yaml
