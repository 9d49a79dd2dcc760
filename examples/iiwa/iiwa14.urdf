<?xml version="1.0"?>
<!-- KUKA LBR iiwa 14 R820: lengths, axis ranges and speeds as published by KUKA;
     written by asqrl (tools/make_iiwa_urdf.py), drawn with primitive shapes. -->
<robot name="iiwa14">
  <material name="white"><color rgba="0.93 0.93 0.93 1"/></material>
  <material name="orange"><color rgba="1.0 0.42 0.04 1"/></material>
  <material name="grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <material name="cup"><color rgba="0.85 0.3 0.25 1"/></material>
  <link name="iiwa_link_0">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0.0 0.0 0.18" rpy="0.0 0.0 0.0"/><geometry><cylinder radius="0.06" length="0.36"/></geometry><material name="white"/></visual>
  </link>
  <link name="iiwa_link_1">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.07"/></geometry><material name="orange"/></visual>
  </link>
  <link name="iiwa_link_2">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.07"/></geometry><material name="orange"/></visual>
    <visual><origin xyz="0.0 -0.21 0.0" rpy="0.0 1.5707963267948966 -1.5707963267948966"/><geometry><cylinder radius="0.06" length="0.42"/></geometry><material name="white"/></visual>
  </link>
  <link name="iiwa_link_3">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.07"/></geometry><material name="orange"/></visual>
  </link>
  <link name="iiwa_link_4">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.07"/></geometry><material name="orange"/></visual>
    <visual><origin xyz="0.0 0.2 0.0" rpy="0.0 1.5707963267948966 1.5707963267948966"/><geometry><cylinder radius="0.06" length="0.4"/></geometry><material name="white"/></visual>
  </link>
  <link name="iiwa_link_5">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.07"/></geometry><material name="orange"/></visual>
  </link>
  <link name="iiwa_link_6">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.07"/></geometry><material name="orange"/></visual>
    <visual><origin xyz="0.0 -0.063 0.0" rpy="0.0 1.5707963267948966 -1.5707963267948966"/><geometry><cylinder radius="0.06" length="0.126"/></geometry><material name="white"/></visual>
  </link>
  <link name="iiwa_link_7">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 -0.01"/><geometry><cylinder radius="0.05" length="0.02"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="iiwa_joint_1" type="revolute">
    <parent link="iiwa_link_0"/><child link="iiwa_link_1"/>
    <origin xyz="0.0 0.0 0.36" rpy="0.0 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="320.0" velocity="1.4835298641951802"/>
  </joint>
  <joint name="iiwa_joint_2" type="revolute">
    <parent link="iiwa_link_1"/><child link="iiwa_link_2"/>
    <origin xyz="0.0 0.0 0.0" rpy="-1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="320.0" velocity="1.4835298641951802"/>
  </joint>
  <joint name="iiwa_joint_3" type="revolute">
    <parent link="iiwa_link_2"/><child link="iiwa_link_3"/>
    <origin xyz="0.0 -0.42 0.0" rpy="1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="176.0" velocity="1.7453292519943295"/>
  </joint>
  <joint name="iiwa_joint_4" type="revolute">
    <parent link="iiwa_link_3"/><child link="iiwa_link_4"/>
    <origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="176.0" velocity="1.3089969389957472"/>
  </joint>
  <joint name="iiwa_joint_5" type="revolute">
    <parent link="iiwa_link_4"/><child link="iiwa_link_5"/>
    <origin xyz="0.0 0.4 0.0" rpy="-1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9670597283903604" upper="2.9670597283903604" effort="110.0" velocity="2.2689280275926285"/>
  </joint>
  <joint name="iiwa_joint_6" type="revolute">
    <parent link="iiwa_link_5"/><child link="iiwa_link_6"/>
    <origin xyz="0.0 0.0 0.0" rpy="-1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.0943951023931953" upper="2.0943951023931953" effort="40.0" velocity="2.356194490192345"/>
  </joint>
  <joint name="iiwa_joint_7" type="revolute">
    <parent link="iiwa_link_6"/><child link="iiwa_link_7"/>
    <origin xyz="0.0 -0.126 0.0" rpy="1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0543261909900767" upper="3.0543261909900767" effort="40.0" velocity="2.356194490192345"/>
  </joint>
  <link name="iiwa_gripper">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0.0 0.0 0.075" rpy="0.0 0.0 0.0"/><geometry><cylinder radius="0.035" length="0.15"/></geometry><material name="grey"/></visual>
  </link>
  <joint name="iiwa_gripper_joint" type="fixed">
    <parent link="iiwa_link_7"/><child link="iiwa_gripper"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="cup">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.04" length="0.1"/></geometry><material name="cup"/></visual>
  </link>
  <joint name="cup_joint" type="fixed">
    <parent link="iiwa_gripper"/><child link="cup"/>
    <origin xyz="0 0 0.15" rpy="3.141592653589793 0.0 0.0"/>
  </joint>
</robot>
