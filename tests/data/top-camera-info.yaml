# A calibration of the fixture's top camera in ROS camera_info form (the
# camera_calibration package's output): 1280x720, about 70 degrees across, the
# principal point off centre and a plumb_bob lens with visible barrel distortion
# (k1 = -0.12: 17 pixels at the image corners). A test fixture, not a real
# calibration: tag-filter/tests/images.rs renders through it and solves with it.
image_width: 1280
image_height: 720
camera_name: top
camera_matrix:
  rows: 3
  cols: 3
  data: [912.4, 0, 646.3, 0, 911.8, 355.1, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.12, 0.05, 0.0008, -0.0005, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [912.4, 0, 646.3, 0, 0, 911.8, 355.1, 0, 0, 0, 1, 0]
