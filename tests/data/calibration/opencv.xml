<?xml version="1.0"?>
<opencv_storage>
<image_width>640</image_width>
<image_height>480</image_height>
<camera_matrix type_id="opencv-matrix">
  <rows>3</rows>
  <cols>3</cols>
  <dt>d</dt>
  <data>
    6.0451e+02 0. 3.2217e+02 0. 6.0388e+02 2.3904e+02 0. 0. 1.</data></camera_matrix>
<distortion_coefficients type_id="opencv-matrix">
  <rows>1</rows>
  <cols>5</cols>
  <dt>d</dt>
  <data>
    -4.112e-02 5.31e-02 -2.1e-04 3.3e-04 -2.04e-02</data></distortion_coefficients>
</opencv_storage>
