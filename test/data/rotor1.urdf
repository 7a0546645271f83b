<?xml version="1.0"?>
<!-- One-joint rotor about the vertical z axis, for tests: gravity does no work on the joint and
     there is no Coriolis term, so M = I (constant) and q_ddot = (tau + tau_d - tau_f) / I.
     The rotor is a disc of mass 2.0 kg, radius 0.5 m on the axis: I = m r^2 / 2 = 0.25 kg m^2;
     an arm frame offset along x gives the tool point. -->
<robot name="rotor1">
  <link name="base_link"/>
  <joint name="spin" type="revolute">
    <parent link="base_link"/>
    <child link="disc"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1000.0" upper="1000.0" effort="100.0" velocity="100.0"/>
  </joint>
  <link name="disc">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.125" ixy="0" ixz="0" iyy="0.125" iyz="0" izz="0.25"/>
    </inertial>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="disc"/>
    <child link="tool0"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>
