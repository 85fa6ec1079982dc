<?xml version="1.0"?>
<!-- Planar 4R arm in a horizontal plane (all axes along z): links 0.2, 0.2, 0.15, 0.1 m,
     slender-rod inertias with motor masses near the distal joints; a 2-D self-motion test case. -->
<robot name="planar_4r">
  <link name="base_link"/>
  <link name="link1">
    <inertial>
      <origin xyz="0.12 0 0" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.0021000000000000007" iyy="0.010500000000000002" izz="0.010500000000000002" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0.12 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.0011000000000000003" iyy="0.005500000000000001" izz="0.005500000000000001" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0.09 0 0" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.0004" iyy="0.002" izz="0.002" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <link name="link4">
    <inertial>
      <origin xyz="0.06 0 0" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.00015000000000000001" iyy="0.00075" izz="0.00075" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <link name="tool"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14159" upper="3.14159" effort="60" velocity="5"/>
  </joint>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="20" velocity="6"/>
  </joint>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="10" velocity="8"/>
  </joint>
  <joint name="joint4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0.15 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="5" velocity="10"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="link4"/>
    <child link="tool"/>
    <origin xyz="0.1 0 0" rpy="0 0 0"/>
  </joint>
</robot>
