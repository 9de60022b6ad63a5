image_width: 640
image_height: 480
camera_name: head_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [615.2, 0, 318.4, 0, 613.9, 242.1, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.2412, 0.0873, 0.0012, -0.0007, -0.0141]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [560.1, 0, 317.0, 0, 0, 581.5, 243.2, 0, 0, 0, 1, 0]
