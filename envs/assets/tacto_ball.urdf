<?xml version="1.0"?>
<!-- The PushBall ball (radius 30 mm, envs/push.py BALL_RADIUS) for the TACTO backend, which loads
     the touched objects' visual meshes from URDFs (urdfpy; xml version 1.0). Written for this
     project; a test checks the size against envs/push.py. -->
<robot name="tacto_ball">
  <link name="ball">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="3.6e-5" ixy="0" ixz="0" iyy="3.6e-5" iyz="0" izz="3.6e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.03"/></geometry>
    </visual>
  </link>
</robot>
