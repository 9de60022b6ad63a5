<?xml version="1.0"?>
<opencv_storage>
<calibrationDate>"Tue Dec 15 11:02:47 2026"</calibrationDate>
<framesCount>30</framesCount>
<cameraResolution>
  1280 720</cameraResolution>
<cameraMatrix type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    9.2514e+02 0. 6.4112e+02 0. 9.2461e+02 3.5877e+02 0. 0. 1.</data></cameraMatrix>
<cameraMatrix_std_dev type_id="opencv-matrix">
  <rows>4</rows>
  <cols>1</cols>
  <dt>d</dt>
  <data>
    1.21 1.19 0.84 0.77</data></cameraMatrix_std_dev>
<dist_coeffs type_id="opencv-matrix">
  <rows>1</rows>
  <cols>5</cols>
  <dt>d</dt>
  <data>
    1.072e-01 -2.415e-01 6.0e-04 -2.1e-03 1.104e-01</data></dist_coeffs>
<dist_coeffs_std_dev type_id="opencv-matrix">
  <rows>5</rows>
  <cols>1</cols>
  <dt>d</dt>
  <data>
    4.e-03 2.e-02 3.e-04 3.e-04 3.e-02</data></dist_coeffs_std_dev>
<avg_reprojection_error>2.4406e-01</avg_reprojection_error>
</opencv_storage>
