image_width: 1280
image_height: 800
camera_name: fisheye
camera_matrix:
  rows: 3
  cols: 3
  data: [451.3, 0, 639.1, 0, 450.8, 401.6, 0, 0, 1]
distortion_model: equidistant
distortion_coefficients:
  rows: 1
  cols: 4
  data: [-0.0121, 0.0317, -0.0265, 0.0068]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [451.3, 0, 639.1, 0, 0, 450.8, 401.6, 0, 0, 0, 1, 0]
