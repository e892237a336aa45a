<?xml version="1.0"?>
<!-- The PushBox box (50 mm cube, envs/push.py BOX_SIDE) for the TACTO backend, which loads the
     touched objects' visual meshes from URDFs (urdfpy; xml version 1.0). Written for this
     project; a test checks the size against envs/push.py. -->
<robot name="tacto_box">
  <link name="box">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="4.17e-5" ixy="0" ixz="0" iyy="4.17e-5" iyz="0" izz="4.17e-5"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 0.05"/></geometry>
    </visual>
  </link>
</robot>
