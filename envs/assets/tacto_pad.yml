# TACTO 0.0.3 configuration of the project's gel pad (envs/tactile_sensor.py, backend "tacto"),
# written for this project after TACTO's config_digit.yml. Frame: the pad surface frame of the
# pybullet backend (x = outward normal, origin at the centre of the gel surface). Metres, degrees.
# A test checks these numbers against PAD_SIZE_M and CAMERA_DISTANCE_M in envs/tactile_sensor.py.
sensor:
  camera:
    - cam0:
      # 0.1 m behind the gel, as the pybullet backend's camera: close to orthographic.
      position: [-0.1, 0, 0]
      # looking along +x, image right = +y, image down = +z (the pybullet backend's image axes)
      orientation: [-90, 0, 90]
      # the 22 mm pad fills the (square) image: 2 atan(11 mm / 100 mm)
      yfov: 12.5546
      # 7 mm in front of the gel surface: twice the 3 mm gel plus 1 mm, as the pybullet backend
      znear: 0.093
      lightIDList: [0, 1, 2]

  gel:
    origin: [0, 0, 0]
    # a flat gel (the pad is flat), a little larger than the 22 mm field so that it covers the
    # image to its edges
    width: 0.026
    height: 0.026
    curvature: False

  lights:
    # three coloured point lights 17 mm behind the gel on a 20 mm circle, as in config_digit.yml
    origin: [-0.017, 0, 0]
    polar: True
    xrtheta:
      xs: [0, 0, 0]
      rs: [0.02, 0.02, 0.02]
      thetas: [30, 150, 270]
    colors: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    intensities: [1, 1, 1]

  noise:
    # TACTO draws its noise from numpy's global generator: off, so that a seed fixes an episode
    color:
      mean: 0
      std: 0

  force:
    # Off: PyBullet's soft pad contact already lets the object sink into the gel, and the pose
    # handed to TACTO is that sunk pose; TACTO's force shift would count the press twice.
    enable: False
