# Example camera file (ROS camera_info layout): a 1280x720 webcam with a 78 deg lens and mild
# barrel distortion. Replace with the output of `hil calibrate intrinsics ... -o camera.yaml`.
image_width: 1280
image_height: 720
camera_name: logitech_c920_example
camera_matrix:
  rows: 3
  cols: 3
  data: [790.3341801824, 0.0, 639.5, 0.0, 790.3341801824, 359.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.08, 0.03, 0.0, 0.0, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [790.3341801824, 0.0, 639.5, 0.0, 0.0, 790.3341801824, 359.5, 0.0, 0.0, 0.0,
    1.0, 0.0]
