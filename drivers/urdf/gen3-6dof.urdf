<?xml version="1.0"?>
<robot name="gen3-6dof">
  <link name="base_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    
  </link>
  <link name="link_1">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0.0026875 -0.06419" rpy="-3.09974919939 -0 0"/><geometry><cylinder radius="0.04" length="0.128492"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_1" type="continuous">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0.15643000000000001" rpy="-3.1415999999999999 0 0"/><axis xyz="0 0 1"/><limit effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_2">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 -0.205 0" rpy="1.57079632679 -0 0"/><geometry><cylinder radius="0.04" length="0.41"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0 0.0053749999999999996 -0.12837999999999999" rpy="1.5708 0 0"/><axis xyz="0 0 1"/><limit lower="-2.24" upper="2.24" effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_3">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0.104215 -0.0031875" rpy="-1.60137260274 -0 0"/><geometry><cylinder radius="0.04" length="0.208527"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_3" type="revolute">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0 -0.40999999999999998 0" rpy="3.1415999999999999 0 0"/><axis xyz="0 0 1"/><limit lower="-2.57" upper="2.57" effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_4">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 -8.7525e-05 -0.052965" rpy="3.13994014872 -0 0"/><geometry><cylinder radius="0.04" length="0.10593"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_4" type="continuous">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0 0.20843 -0.0063749999999999996" rpy="1.5708 0 0"/><axis xyz="0 0 1"/><limit effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_5">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0.052965 -8.7525e-05" rpy="-1.57244883166 -0 0"/><geometry><cylinder radius="0.04" length="0.10593"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_5" type="revolute">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0 -0.00017505 -0.10593" rpy="-1.5708 0 0"/><axis xyz="0 0 1"/><limit lower="-2.09" upper="2.09" effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_6">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.0307625" rpy="3.14159265359 -0 0"/><geometry><cylinder radius="0.04" length="0.061525"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_6" type="continuous">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0 0.10593 -0.00017505" rpy="1.5708 0 0"/><axis xyz="0 0 1"/><limit effort="100" velocity="0.8727"/>
  </joint>
  <link name="ee">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="link_6"/><child link="ee"/>
    <origin xyz="0 0 -0.061525" rpy="7.34641020659e-06 -0 3.14158530718"/>
  </joint>
  <link name="camera">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.05"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.02" rpy="0 0 0"/><geometry><box size="0.04 0.04 0.04"/></geometry><material name="cam"><color rgba="0.1 0.1 0.1 1"/></material></visual>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="ee"/><child link="camera"/>
    <origin xyz="0 -0.05639 0.00305" rpy="3.14159265359 -3.23108914887e-15 3.14159265359"/>
  </joint>
</robot>
