# Paper P1 with the robots' poses measured by the overhead webcam and marker tracker, as in the
# paper's e-puck experiments. On the sim backend the scene is rendered by vision.synthetic (the
# real tracker then runs on those frames: its poses, not the plants' truth, feed the bus); on
# hardware the lab file's camera is used. Everything else is p1_formation.yaml.
extends: p1_formation.yaml
experiment: p1_formation_camera
description: >
  P1 leader-follower formation (CA, NFC, ANFFC) with poses from the ArUco tracker on an overhead
  camera (rendered on the sim backend).
pose_source:
  kind: camera
  arena: arena.example.yaml      # markers F1 1, F2 2, F3 3, L 4 (DICT_4X4_50, 5 cm, 5 cm high)
  camera: camera.example.yaml    # 1280x720, 78 deg lens, mild barrel distortion
  resolution: [1280, 720]
  synthetic:                     # sim backend only: where the rendered camera hangs
    position_m: [0.33, 0.35, 1.75]   # 1.75 m over the table, ~13 deg tilt
    look_at_m: [0.33, 0.75, 0.0]
    blur_sigma_px: 0.6
    noise_sigma: 2.0
    gradient: 0.1
    vignette: 0.1
    supersample: 2
