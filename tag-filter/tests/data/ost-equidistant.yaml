image_width: 848
image_height: 800
camera_name: fisheye_cam
camera_matrix:
  rows: 3
  cols: 3
  data: [285.72,   0.  , 418.54,
           0.  , 286.11, 404.02,
           0.  ,   0.  ,   1.  ]
distortion_model: equidistant
distortion_coefficients:
  rows: 1
  cols: 4
  data: [-0.007100, 0.043100, -0.040800, 0.007600]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1., 0., 0.,
         0., 1., 0.,
         0., 0., 1.]
projection_matrix:
  rows: 3
  cols: 4
  data: [285.72,   0.  , 418.54,   0.  ,
           0.  , 286.11, 404.02,   0.  ,
           0.  ,   0.  ,   1.  ,   0.  ]
