<?xml version="1.0"?>
<robot name="jaco2">
  <link name="base_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    
  </link>
  <link name="link_1">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.13775" rpy="3.14159265359 -0 0"/><geometry><cylinder radius="0.035" length="0.2755"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_1" type="continuous">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0" rpy="3.14159265359 -0 0"/><axis xyz="0 0 -1"/><limit effort="100" velocity="0.628319"/>
  </joint>
  <link name="link_2">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.0455"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0 0 -0.2755" rpy="1.57079632679 -0 0"/><axis xyz="0 0 1"/><limit lower="0.820304748437" upper="5.46288055874" effort="100" velocity="0.628319"/>
  </joint>
  <link name="link_3">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.205" rpy="3.14159265359 -0 0"/><geometry><cylinder radius="0.035" length="0.41"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_3" type="continuous">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0 0 0" rpy="1.57079632679 -0 0"/><axis xyz="0 0 1"/><limit effort="100" velocity="0.628319"/>
  </joint>
  <link name="link_4">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.0049" rpy="3.14159265359 -0 0"/><geometry><cylinder radius="0.035" length="0.0098"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0 0 -0.41" rpy="1.57079632679 -0 0"/><axis xyz="0 0 1"/><limit lower="0.523598775598" upper="5.75958653158" effort="100" velocity="0.628319"/>
  </joint>
  <link name="link_5">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.15555" rpy="3.14159265359 -0 0"/><geometry><cylinder radius="0.035" length="0.3111"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_5" type="continuous">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0 0 -0.0098" rpy="1.57079632679 -0 0"/><axis xyz="0 0 1"/><limit effort="100" velocity="0.837758"/>
  </joint>
  <link name="link_6">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.0455"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0 0 -0.3111" rpy="1.57079632679 -0 0"/><axis xyz="0 0 1"/><limit lower="1.1344640138" upper="5.14872129338" effort="100" velocity="0.837758"/>
  </joint>
  <link name="link_7">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.1319" rpy="3.14159265359 -0 0"/><geometry><cylinder radius="0.035" length="0.2638"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_7" type="continuous">
    <parent link="link_6"/><child link="link_7"/>
    <origin xyz="0 0 0" rpy="1.57079632679 -0 0"/><axis xyz="0 0 1"/><limit effort="100" velocity="0.837758"/>
  </joint>
  <link name="ee">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="link_7"/><child link="ee"/>
    <origin xyz="0 0 -0.2638" rpy="-2.44929359829e-16 -0 0"/>
  </joint>
  <link name="camera">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.05"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.02" rpy="0 0 0"/><geometry><box size="0.04 0.04 0.04"/></geometry><material name="cam"><color rgba="0.1 0.1 0.1 1"/></material></visual>
  </link>
  <joint name="camera_joint" type="fixed">
    <parent link="ee"/><child link="camera"/>
    <origin xyz="0.0026 -0.0075 0.0118" rpy="3.14159265359 -0 0"/>
  </joint>
</robot>
