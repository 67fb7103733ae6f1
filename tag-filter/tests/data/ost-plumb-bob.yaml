image_width: 1280
image_height: 720
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [912.71838,   0.     , 651.41254,
           0.     , 911.07593, 362.62939,
           0.     ,   0.     ,   1.     ]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.112341, -0.231567, 0.001234, -0.000871, 0.084512]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1., 0., 0.,
         0., 1., 0.,
         0., 0., 1.]
projection_matrix:
  rows: 3
  cols: 4
  data: [921.34521,   0.     , 650.77783,   0.     ,
           0.     , 922.11963, 362.1333 ,   0.     ,
           0.     ,   0.     ,   1.     ,   0.     ]
