<?xml version="1.0"?>
<!-- Kinova Jaco 2, 7 DoF, spherical wrist (j2s7s300), drawn with primitive shapes.
     Joint origins follow Kinova's published description; written by asqrl. -->
<robot name="j2s7s300">
  <material name="carbon"><color rgba="0.15 0.15 0.17 1"/></material>
  <material name="ring"><color rgba="0.55 0.55 0.6 1"/></material>
  <material name="cup"><color rgba="0.92 0.92 0.88 1"/></material>
  <material name="coffee"><color rgba="0.35 0.2 0.1 1"/></material>
  <link name="base_link">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0.075"/><geometry><cylinder radius="0.045" length="0.15"/></geometry><material name="carbon"/></visual>
  </link>
  <link name="link_1">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0.0 0.0008 -0.059375" rpy="0.0 3.1281197846287587 1.5707963267948966"/><geometry><cylinder radius="0.04" length="0.118761"/></geometry><material name="carbon"/></visual>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.046"/></geometry><material name="ring"/></visual>
  </link>
  <link name="link_2">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0.0 -0.1025 0.0" rpy="0.0 1.5707963267948966 -1.5707963267948966"/><geometry><cylinder radius="0.04" length="0.205"/></geometry><material name="carbon"/></visual>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.046"/></geometry><material name="ring"/></visual>
  </link>
  <link name="link_3">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0.0 0.0 -0.1025" rpy="0.0 3.141592653589793 0.0"/><geometry><cylinder radius="0.04" length="0.205"/></geometry><material name="carbon"/></visual>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.046"/></geometry><material name="ring"/></visual>
  </link>
  <link name="link_4">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0.0 0.10365 -0.0057" rpy="0.0 1.6257337548311352 1.5707963267948966"/><geometry><cylinder radius="0.04" length="0.207613"/></geometry><material name="carbon"/></visual>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.046"/></geometry><material name="ring"/></visual>
  </link>
  <link name="link_5">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0.0 0.0 -0.051875" rpy="0.0 3.141592653589793 0.0"/><geometry><cylinder radius="0.032" length="0.10375"/></geometry><material name="carbon"/></visual>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.0368"/></geometry><material name="ring"/></visual>
  </link>
  <link name="link_6">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0.0 0.051875 0.0" rpy="0.0 1.5707963267948966 1.5707963267948966"/><geometry><cylinder radius="0.032" length="0.10375"/></geometry><material name="carbon"/></visual>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.0368"/></geometry><material name="ring"/></visual>
  </link>
  <link name="link_7">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0.0 0.0 -0.08" rpy="0.0 3.141592653589793 0.0"/><geometry><cylinder radius="0.032" length="0.16"/></geometry><material name="carbon"/></visual>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.0368"/></geometry><material name="ring"/></visual>
  </link>
  <joint name="joint_1" type="continuous">
    <parent link="base_link"/><child link="link_1"/>
    <origin xyz="0.0 0.0 0.15675" rpy="0.0 3.141592653589793 0.0"/><axis xyz="0 0 1"/>
    <limit effort="40" velocity="1"/>
  </joint>
  <joint name="joint_2" type="revolute">
    <parent link="link_1"/><child link="link_2"/>
    <origin xyz="0.0 0.0016 -0.11875" rpy="-1.5707963267948966 0.0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="0.8203" upper="5.4629" effort="40" velocity="1"/>
  </joint>
  <joint name="joint_3" type="continuous">
    <parent link="link_2"/><child link="link_3"/>
    <origin xyz="0.0 -0.205 0.0" rpy="-1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit effort="40" velocity="1"/>
  </joint>
  <joint name="joint_4" type="revolute">
    <parent link="link_3"/><child link="link_4"/>
    <origin xyz="0.0 0.0 -0.205" rpy="1.5707963267948966 0.0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="0.5236" upper="5.7596" effort="40" velocity="1"/>
  </joint>
  <joint name="joint_5" type="continuous">
    <parent link="link_4"/><child link="link_5"/>
    <origin xyz="0.0 0.2073 -0.0114" rpy="-1.5707963267948966 0.0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit effort="40" velocity="1"/>
  </joint>
  <joint name="joint_6" type="revolute">
    <parent link="link_5"/><child link="link_6"/>
    <origin xyz="0.0 0.0 -0.10375" rpy="1.5707963267948966 0.0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="1.1345" upper="5.1487" effort="40" velocity="1"/>
  </joint>
  <joint name="joint_7" type="continuous">
    <parent link="link_6"/><child link="link_7"/>
    <origin xyz="0.0 0.10375 0.0" rpy="-1.5707963267948966 0.0 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit effort="40" velocity="1"/>
  </joint>
  <link name="end_effector">
    <inertial><origin xyz="0 0 0"/><mass value="0.5"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 -0.05"/><geometry><box size="0.07 0.09 0.08"/></geometry><material name="ring"/></visual>
    <visual><origin xyz="0 0 0.0" rpy="0 1.5707963 0"/><geometry><cylinder radius="0.04" length="0.1"/></geometry><material name="cup"/></visual>
    <visual><origin xyz="0.045 0 0.0" rpy="0 1.5707963 0"/><geometry><cylinder radius="0.036" length="0.012"/></geometry><material name="coffee"/></visual>
  </link>
  <joint name="end_effector_joint" type="fixed">
    <parent link="link_7"/><child link="end_effector"/>
    <origin xyz="0.0 0.0 -0.16" rpy="3.141592653589793 0.0 1.5707963267948966"/>
  </joint>
</robot>
