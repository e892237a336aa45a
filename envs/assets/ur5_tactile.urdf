<?xml version="1.0"?>
<!-- UR5-like 6-DoF arm built from primitive shapes, with a straight finger and a tactile gel pad.
     Joint offsets: Universal Robots UR5 (ur_description ur5.urdf.xacro: d1 0.089159,
     shoulder offset 0.13585, elbow offset -0.1197, a2 0.425, a3 0.39225, d4 0.093 (as in the
     xacro), d5 0.09465, d6 0.0823). Masses: UR5 link masses from the same file.
     Tool, from shared/notes/push-task-facts.md: the flange axis points into the slope; a finger
     100 mm long with a 16 mm square section carries a 22 x 22 x 3 mm pad on its front face.
     The pad link frame sits on the gel surface: x = outward normal, y = lateral, z = towards the
     flange's far end (into the slope). -->
<robot name="ur5_tactile">
  <material name="grey"><color rgba="0.6 0.6 0.62 1"/></material>
  <material name="blue"><color rgba="0.25 0.4 0.7 1"/></material>
  <material name="dark"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="gel"><color rgba="0.85 0.85 0.9 1"/></material>

  <link name="base_link">
    <inertial><origin xyz="0 0 0.03"/><mass value="4.0"/>
      <inertia ixx="0.0044" ixy="0" ixz="0" iyy="0.0044" iyz="0" izz="0.0072"/></inertial>
    <visual><origin xyz="0 0 0.03"/><geometry><cylinder radius="0.075" length="0.06"/></geometry>
      <material name="grey"/></visual>
    <collision><origin xyz="0 0 0.03"/><geometry><cylinder radius="0.075" length="0.06"/></geometry></collision>
  </link>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/><child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="150" velocity="3.15"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="shoulder_link">
    <inertial><mass value="3.7"/>
      <inertia ixx="0.0103" ixy="0" ixz="0" iyy="0.0103" iyz="0" izz="0.0067"/></inertial>
    <visual><geometry><cylinder radius="0.06" length="0.15"/></geometry><material name="blue"/></visual>
    <collision><geometry><cylinder radius="0.06" length="0.15"/></geometry></collision>
  </link>

  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/><child link="upper_arm_link"/>
    <origin xyz="0 0.13585 0" rpy="0 1.570796 0"/><axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="150" velocity="3.15"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="upper_arm_link">
    <inertial><origin xyz="0 0 0.2125"/><mass value="8.393"/>
      <inertia ixx="0.1339" ixy="0" ixz="0" iyy="0.1339" iyz="0" izz="0.0151"/></inertial>
    <visual><origin xyz="0 0 0.2125"/><geometry><cylinder radius="0.054" length="0.425"/></geometry>
      <material name="grey"/></visual>
    <collision><origin xyz="0 0 0.2125"/><geometry><cylinder radius="0.054" length="0.425"/></geometry></collision>
  </link>

  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/><child link="forearm_link"/>
    <origin xyz="0 -0.1197 0.425" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="150" velocity="3.15"/>
    <dynamics damping="0.5"/>
  </joint>
  <link name="forearm_link">
    <inertial><origin xyz="0 0 0.196"/><mass value="2.275"/>
      <inertia ixx="0.0312" ixy="0" ixz="0" iyy="0.0312" iyz="0" izz="0.0041"/></inertial>
    <visual><origin xyz="0 0 0.196"/><geometry><cylinder radius="0.04" length="0.39225"/></geometry>
      <material name="grey"/></visual>
    <collision><origin xyz="0 0 0.196"/><geometry><cylinder radius="0.04" length="0.39225"/></geometry></collision>
  </link>

  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/><child link="wrist_1_link"/>
    <origin xyz="0 0 0.39225" rpy="0 1.570796 0"/><axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="28" velocity="3.2"/>
    <dynamics damping="0.2"/>
  </joint>
  <link name="wrist_1_link">
    <inertial><origin xyz="0 0.093 0"/><mass value="1.219"/>
      <inertia ixx="0.0026" ixy="0" ixz="0" iyy="0.0026" iyz="0" izz="0.0022"/></inertial>
    <visual><origin xyz="0 0.093 0" rpy="1.570796 0 0"/><geometry><cylinder radius="0.04" length="0.1"/></geometry>
      <material name="blue"/></visual>
    <collision><origin xyz="0 0.093 0" rpy="1.570796 0 0"/><geometry><cylinder radius="0.04" length="0.1"/></geometry></collision>
  </link>

  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/><child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="28" velocity="3.2"/>
    <dynamics damping="0.2"/>
  </joint>
  <link name="wrist_2_link">
    <inertial><origin xyz="0 0 0.09465"/><mass value="1.219"/>
      <inertia ixx="0.0026" ixy="0" ixz="0" iyy="0.0026" iyz="0" izz="0.0022"/></inertial>
    <visual><origin xyz="0 0 0.09465"/><geometry><cylinder radius="0.04" length="0.1"/></geometry>
      <material name="blue"/></visual>
    <collision><origin xyz="0 0 0.09465"/><geometry><cylinder radius="0.04" length="0.1"/></geometry></collision>
  </link>

  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/><child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="28" velocity="3.2"/>
    <dynamics damping="0.2"/>
  </joint>
  <link name="wrist_3_link">
    <inertial><origin xyz="0 0.07 0"/><mass value="0.1879"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0002"/></inertial>
    <visual><origin xyz="0 0.06 0" rpy="1.570796 0 0"/><geometry><cylinder radius="0.04" length="0.045"/></geometry>
      <material name="dark"/></visual>
    <collision><origin xyz="0 0.06 0" rpy="1.570796 0 0"/><geometry><cylinder radius="0.04" length="0.045"/></geometry></collision>
  </link>

  <!-- flange frame: z along the wrist_3 axis, pointing away from the wrist -->
  <joint name="flange_joint" type="fixed">
    <parent link="wrist_3_link"/><child link="flange"/>
    <origin xyz="0 0.0823 0" rpy="-1.570796 0 0"/>
  </joint>
  <link name="flange">
    <inertial><origin xyz="0 0 0.05"/><mass value="0.05"/>
      <inertia ixx="0.00004" ixy="0" ixz="0" iyy="0.00004" iyz="0" izz="0.000002"/></inertial>
    <visual><origin xyz="0 0 0.05"/><geometry><box size="0.016 0.016 0.1"/></geometry><material name="dark"/></visual>
    <collision><origin xyz="0 0 0.05"/><geometry><box size="0.016 0.016 0.1"/></geometry></collision>
  </link>

  <!-- gel pad on the finger's front face (+x), flush with the finger tip -->
  <joint name="pad_joint" type="fixed">
    <parent link="flange"/><child link="pad"/>
    <origin xyz="0.011 0 0.089" rpy="0 0 0"/>
  </joint>
  <link name="pad">
    <inertial><origin xyz="-0.0015 0 0"/><mass value="0.005"/>
      <inertia ixx="0.0000004" ixy="0" ixz="0" iyy="0.0000002" iyz="0" izz="0.0000002"/></inertial>
    <visual><origin xyz="-0.0015 0 0"/><geometry><box size="0.003 0.022 0.022"/></geometry><material name="gel"/></visual>
    <collision><origin xyz="-0.0015 0 0"/><geometry><box size="0.003 0.022 0.022"/></geometry></collision>
  </link>
</robot>
