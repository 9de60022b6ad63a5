%YAML:1.0
---
calibration_time: "Tue 15 Dec 2026 10:40:02 UTC"
nframes: 31
image_width: 1280
image_height: 800
board_width: 9
board_height: 6
square_size: 2.5000000372529030e-02
flags: 0
fisheye_model: 1
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 4.5210e+02, 0., 6.4033e+02, 0., 4.5177e+02, 3.9982e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 4
   cols: 1
   dt: d
   data: [ -1.1870e-02, 3.0910e-02, -2.5830e-02, 6.5400e-03 ]
avg_reprojection_error: 3.1102e-01
