%YAML:1.0
---
calibration_time: "Tue Dec 22 10:04:51 2026"
nr_of_frames: 25
image_width: 1280
image_height: 800
board_width: 9
board_height: 6
square_size: 25.
# flags:  +fix_skew +recompute_extrinsic
flags: 10
fisheye_model: 1
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 4.3122316284179688e+02, 0., 6.4211791992187500e+02, 0.,
       4.3089047241210938e+02, 4.0163394165039062e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 4
   cols: 1
   dt: d
   data: [ -1.2435172498226166e-02, 4.4123239815235138e-02,
       -3.9731368422508240e-02, 9.8513606935739517e-03 ]
avg_reprojection_error: 3.1241607666015625e-01
