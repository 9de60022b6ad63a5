cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.0141, 0.0358, -0.0312, 0.0087]
  distortion_model: equidistant
  intrinsics: [380.81, 380.34, 510.29, 514.35]
  resolution: [1024, 1024]
  rostopic: /cam0/image_raw
cam1:
  T_cn_cnm1:
  - [0.9999, -0.0023, 0.0097, -0.1011]
  - [0.0023, 0.9999, 0.0011, -0.0002]
  - [-0.0097, -0.0011, 0.9999, 0.0001]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: pinhole
  distortion_coeffs: [-0.0138, 0.0351, -0.0309, 0.0085]
  distortion_model: equidistant
  intrinsics: [381.02, 380.59, 507.41, 512.20]
  resolution: [1024, 1024]
  rostopic: /cam1/image_raw
