<!-- PROVISIONAL placeholder until problems/calibrate_paper_3r.py writes the calibrated file. -->
<robot name="paper_3r">
<link name="base_link"/>
<link name="link1"><inertial><origin xyz="0.15 0 0"/><mass value="8"/><inertia ixx="0.01" iyy="0.05" izz="0.05" ixy="0" ixz="0" iyz="0"/></inertial></link>
<link name="link2"><inertial><origin xyz="0.15 0 0"/><mass value="2"/><inertia ixx="0.005" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
<link name="link3"><inertial><origin xyz="0.1 0 0"/><mass value="0.5"/><inertia ixx="0.001" iyy="0.003" izz="0.003" ixy="0" ixz="0" iyz="0"/></inertial></link>
<link name="tool"/>
<joint name="joint1" type="revolute"><parent link="base_link"/><child link="link1"/><axis xyz="0 0 1"/><limit lower="-3.14159" upper="3.14159" effort="70" velocity="6"/></joint>
<joint name="joint2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0.2 0 0"/><axis xyz="0 0 1"/><limit lower="-2.9" upper="2.9" effort="15" velocity="8"/></joint>
<joint name="joint3" type="revolute"><parent link="link2"/><child link="link3"/><origin xyz="0.2 0 0"/><axis xyz="0 0 1"/><limit lower="-2.9" upper="2.9" effort="15" velocity="10"/></joint>
<joint name="tool_joint" type="fixed"><parent link="link3"/><child link="tool"/><origin xyz="0.2 0 0"/></joint>
</robot>
