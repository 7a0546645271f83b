<?xml version="1.0"?>
<!-- Two-link planar arm in the vertical x-z plane, for tests: links are slender rods,
     l1 = 1.0 m, m1 = 2.0 kg, l2 = 0.8 m, m2 = 1.0 kg, I_rod = m l^2 / 12 about the centre. -->
<robot name="planar2">
  <link name="base_link"/>
  <joint name="shoulder" type="revolute">
    <parent link="base_link"/>
    <child link="upper"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="200.0" velocity="5.0"/>
  </joint>
  <link name="upper">
    <inertial>
      <origin xyz="0.5 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <!-- rod along x: Iyy = Izz = m l^2 / 12 = 2.0 * 1.0 / 12 -->
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.16667" iyz="0" izz="0.16667"/>
    </inertial>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper"/>
    <child link="fore"/>
    <origin xyz="1.0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.0" upper="3.0" effort="100.0" velocity="5.0"/>
  </joint>
  <link name="fore">
    <inertial>
      <origin xyz="0.4 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <!-- rod along x: Iyy = Izz = 1.0 * 0.64 / 12 -->
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.05333" iyz="0" izz="0.05333"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="fore"/>
    <child link="tool0"/>
    <origin xyz="0.8 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>
