<?xml version="1.0"?>
<robot name="gen3">
  <link name="base_link">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    
  </link>
  <link name="link_1">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0.0026875 -0.06419" rpy="-3.09974919939 -0 0"/><geometry><cylinder radius="0.04" length="0.128492"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_1" type="continuous">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0 0 0.15643000000000001" rpy="3.1415999999999999 2.7629000000000001e-18 -4.9304999999999998e-36"/><axis xyz="0 0 1"/><limit effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_2">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 -0.10519 -0.0031875" rpy="1.60108936718 -0 0"/><geometry><cylinder radius="0.04" length="0.210477"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0 0.0053749999999999996 -0.12837999999999999" rpy="1.5708 2.1343000000000001e-17 -1.1102e-16"/><axis xyz="0 0 1"/><limit lower="-2.24" upper="2.24" effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_3">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0.0031875 -0.10519" rpy="-3.11129961321 -0 0"/><geometry><cylinder radius="0.04" length="0.210477"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_3" type="continuous">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0 -0.21038000000000001 -0.0063749999999999996" rpy="-1.5708 1.2325999999999999e-32 -2.9121999999999998e-16"/><axis xyz="0 0 1"/><limit effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_4">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 -0.104215 -0.0031875" rpy="1.60137260274 -0 0"/><geometry><cylinder radius="0.04" length="0.208527"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0 0.0063749999999999996 -0.21038000000000001" rpy="1.5708 -6.6954000000000003e-17 -1.6652999999999999e-16"/><axis xyz="0 0 1"/><limit lower="-2.57" upper="2.57" effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_5">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 8.7525e-05 -0.052965" rpy="-3.13994014872 -0 0"/><geometry><cylinder radius="0.04" length="0.10593"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_5" type="continuous">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0 -0.20843 -0.0063749999999999996" rpy="-1.5708 2.2204e-16 -6.3730000000000002e-17"/><axis xyz="0 0 1"/><limit effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_6">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 -0.052965 -8.7525e-05" rpy="1.57244883166 -0 0"/><geometry><cylinder radius="0.04" length="0.10593"/></geometry><material name="m"><color rgba="0.95 0.55 0.1 1"/></material></visual>
  </link>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0 0.00017505 -0.10593" rpy="1.5708 9.2075999999999997e-28 -8.2156999999999998e-15"/><axis xyz="0 0 1"/><limit lower="-2.09" upper="2.09" effort="100" velocity="0.8727"/>
  </joint>
  <link name="link_7">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    <visual><origin xyz="0 0 -0.0307625" rpy="3.14159265359 -0 0"/><geometry><cylinder radius="0.04" length="0.061525"/></geometry><material name="m"><color rgba="0.6 0.6 0.65 1"/></material></visual>
  </link>
  <joint name="joint_7" type="continuous">
    <parent link="link_6"/><child link="link_7"/>
    <origin xyz="0 -0.10593 -0.00017505" rpy="-1.5708 -5.5511e-17 9.6396000000000004e-17"/><axis xyz="0 0 1"/><limit effort="100" velocity="0.8727"/>
  </joint>
  <link name="ee">
    <inertial><origin xyz="0 0 0" rpy="0 0 0"/><mass value="0.1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
    
  </link>
  <joint name="ee_joint" type="fixed">
    <parent link="link_7"/><child link="ee"/>
    <origin xyz="0 0 -0.061525" rpy="-3.35355382878e-15 1.09937075168e-32 0"/>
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
