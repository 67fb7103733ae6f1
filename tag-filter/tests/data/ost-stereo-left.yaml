image_width: 640
image_height: 480
camera_name: stereo/left
camera_matrix:
  rows: 3
  cols: 3
  data: [615.12,   0.  , 322.51,
           0.  , 615.93, 241.22,
           0.  ,   0.  ,   1.  ]
distortion_model: rational_polynomial
distortion_coefficients:
  rows: 1
  cols: 8
  data: [0.410000, -0.120000, 0.001100, -0.000900, 0.015000, 0.620000, -0.050000, 0.070000]
rectification_matrix:
  rows: 3
  cols: 3
  data: [ 0.99980001, -0.01999767,  0.00019998,
          0.01999867,  0.99975002, -0.00999783,
          0.        ,  0.00999983,  0.99995   ]
projection_matrix:
  rows: 3
  cols: 4
  data: [600.,   0., 318.,   0.,
           0., 600., 244.,   0.,
           0.,   0.,   1.,   0.]
