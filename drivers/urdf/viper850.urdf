<?xml version="1.0"?>
<robot name="viper850">
  <link name="base_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    
  </link>
  <link name="link_1">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0.0375 0 0.1675" rpy="0 0.220248723391 0"/><geometry><cylinder radius="0.04" length="0.343293"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_1" type="revolute">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0" rpy="0 -0 0"/><axis xyz="0 0 1"/><limit lower="-2.96705972839" upper="2.96705972839" effort="100" velocity="0.7"/>
  </joint>
  <link name="link_2">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0.1825 0 0" rpy="0 1.57079632679 -0"/><geometry><cylinder radius="0.04" length="0.365"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0.075 0 0.335" rpy="-1.57079632679 -0 0"/><axis xyz="0 0 1"/><limit lower="-3.31612557879" upper="0.785398163397" effort="100" velocity="0.7"/>
  </joint>
  <link name="link_3">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0.045 0 0" rpy="0 1.57079632679 -0"/><geometry><cylinder radius="0.04" length="0.09"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0.365 0 0" rpy="0 -0 -3.14159265359"/><axis xyz="0 0 1"/><limit lower="-0.506145483078" upper="4.46804288511" effort="100" velocity="0.7"/>
  </joint>
  <link name="link_4">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0.2025" rpy="0 -0 0"/><geometry><cylinder radius="0.04" length="0.405"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0.09 0 0" rpy="-1.57079632679 -0 0"/><axis xyz="0 0 1"/><limit lower="-3.31612557879" upper="3.31612557879" effort="100" velocity="0.7"/>
  </joint>
  <link name="link_5">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.052"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0 0 0.405" rpy="1.57079632679 -0 0"/><axis xyz="0 0 1"/><limit lower="-2.09439510239" upper="2.09439510239" effort="100" velocity="0.7"/>
  </joint>
  <link name="link_6">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0.0908" rpy="0 -0 0"/><geometry><cylinder radius="0.04" length="0.1816"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0 0 0" rpy="1.57079632679 -1.22464679915e-16 -3.14159265359"/><axis xyz="0 0 1"/><limit lower="-6.28318530718" upper="6.28318530718" effort="100" velocity="0.7"/>
  </joint>
  <link name="flange">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    
  </link>
  <joint name="flange_joint" type="fixed">
    <parent link="link_6"/><child link="flange"/>
    <origin xyz="0 0 0.08" rpy="0 -0 0"/>
  </joint>
  <link name="ee">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="link_6"/><child link="ee"/>
    <origin xyz="0 0 0.1816" rpy="0 -0 0"/>
  </joint>
  <link name="camera">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.05"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.02" rpy="0 0 0"/><geometry><box size="0.04 0.04 0.04"/></geometry><material name="cam"><color rgba="0.1 0.1 0.1 1"/></material></visual>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="ee"/><child link="camera"/>
    <origin xyz="-0.04558630174 -0.00134326752 0.001000828017" rpy="-0.0224623895 0.00236961094463 -1.58401876665"/>
  </joint>
</robot>
