%YAML:1.0
---
calibration_time: "Tue 15 Dec 2026 10:12:31 UTC"
nframes: 24
image_width: 640
image_height: 480
board_width: 9
board_height: 6
square_size: 2.5000000372529030e-02
flags: 0
fisheye_model: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 6.2118e+02, 0., 3.1952e+02, 0., 6.1987e+02, 2.3811e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 1.2173e-01, -2.9118e-01, 8.1e-04, -1.3e-03, 1.5426e-01 ]
avg_reprojection_error: 2.8734e-01
