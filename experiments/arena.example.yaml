# Arena file for `hil track`, `hil calibrate arena` and `pose_source: {kind: camera}`.
# Table frame: x, y on the table [m], z up. Corner markers lie flat on the table with their
# top edge (corners 0->1) toward +y; each robot's marker is centred on the robot, its top edge
# toward the robot's heading, at height_m above the table (e-puck top plate + marker: ~5 cm).
# Print the markers at true size with `hil markers --arena experiments/arena.example.yaml`.
description: P1 table, 4 e-pucks (3 followers, 1 leader), webcam overhead
dictionary: DICT_4X4_50
corner_markers:
  size_m: 0.08
  positions:            # id: [x_m, y_m] of each marker's centre
    40: [-0.60, 0.05]
    41: [1.25, 0.05]
    42: [1.25, 1.45]
    43: [-0.60, 1.45]
robot_markers:
  size_m: 0.05          # side of the black square (not the white quiet zone)
  height_m: 0.05        # marker surface above the table
robots:                 # robot name: marker id (or {id:, size_m:, height_m:}); the ids of
  F1: 1                 # experiments/lab.example.yaml (robots.<name>.marker_id, which win on
  F2: 2                 # hardware)
  F3: 3
  L: 4
camera: camera.example.yaml   # intrinsics (ROS camera_info); `hil calibrate intrinsics`
# table_frame: table.yaml     # fixed camera: default arena.example.table.yaml beside this file,
#                             # where `hil calibrate arena IMAGE --arena ...` writes it; a named
#                             # file must exist; without one (or with null) the frame is solved
#                             # from the corner markers each frame
tracker:
  stale_after_s: 0.15   # not measured for longer: pose marked stale (one missed frame at 10 Hz
                        # is a prediction, two are stale); every pose also says measured, age_s
  coast_s: 0.3          # a missed robot is predicted on its velocity this long, then held
  alpha: 0.9            # alpha-beta filter gains (4 - 2 alpha - beta > 0)
  beta: 0.5
  gate_m: 0.15          # a detection jumping further from the prediction is rejected
  max_size_error: 0.25  # reject markers whose side differs from size_m by more (false ids)
  min_corner_markers: 3 # corner markers needed to (re)solve the table frame
  corner_refinement: edge  # edge: each side of the black square fitted as a line (unbiased);
                        # subpix: OpenCV's cornerSubPix, window subpix_window modules (max 5 px)
