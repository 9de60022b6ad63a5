image_width: 1280
image_height: 720
camera_name: wide
camera_matrix:
  rows: 3
  cols: 3
  data: [905.3, 0, 641.7, 0, 904.8, 362.9, 0, 0, 1]
distortion_model: rational_polynomial
distortion_coefficients:
  rows: 1
  cols: 8
  data: [0.412, -0.118, 0.0004, -0.0009, 0.0021, 0.781, -0.062, 0.0135]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [905.3, 0, 641.7, 0, 0, 904.8, 362.9, 0, 0, 0, 1, 0]
