<?xml version="1.0"?>
<!-- tests/data: problems/robots/paper_3r.urdf with each 0.2 m link a capsule of radius 2 cm
     (a cylinder along the link and a sphere at each end), for the clearance tests. -->
<robot name="paper_3r">
  <link name="base_link"/>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592654" upper="3.141592654" effort="70" velocity="6"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.1 0 0" rpy="0 0 0"/>
      <mass value="4"/>
      <inertia ixx="0.00320001" ixy="0" ixz="0" iyy="0.00640002" iyz="0" izz="0.00640002"/>
    </inertial>
  <collision><origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.02" length="0.2"/></geometry></collision>
    <collision><origin xyz="0 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>
    <collision><origin xyz="0.2 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="15" velocity="8"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.142801 0 0" rpy="0 0 0"/>
      <mass value="3.66841"/>
      <inertia ixx="0.00293474" ixy="0" ixz="0" iyy="0.00586948" iyz="0" izz="0.00586948"/>
    </inertial>
  <collision><origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.02" length="0.2"/></geometry></collision>
    <collision><origin xyz="0 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>
    <collision><origin xyz="0.2 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="15" velocity="10"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.2 0 0" rpy="0 0 0"/>
      <mass value="0.708989"/>
      <inertia ixx="0.000685285" ixy="0" ixz="0" iyy="0.00137057" iyz="0" izz="0.00137057"/>
    </inertial>
  <collision><origin xyz="0.1 0 0" rpy="0 1.5707963267948966 0"/><geometry><cylinder radius="0.02" length="0.2"/></geometry></collision>
    <collision><origin xyz="0 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>
    <collision><origin xyz="0.2 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>
  </link>
  <joint name="tool_joint" type="fixed">
    <parent link="link3"/>
    <child link="tool"/>
    <origin xyz="0.2 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool"/>
</robot>
