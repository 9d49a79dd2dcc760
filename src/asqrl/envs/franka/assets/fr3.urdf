<?xml version="1.0"?>
<!-- Franka Research 3 (FR3): modified DH parameters and joint limits as published by Franka;
     written by asqrl (tools/make_fr3_urdf.py), drawn with primitive shapes. -->
<robot name="fr3">
  <material name="white"><color rgba="0.93 0.93 0.93 1"/></material>
  <material name="grey"><color rgba="0.35 0.35 0.38 1"/></material>
  <material name="cup"><color rgba="0.85 0.3 0.25 1"/></material>
  <link name="fr3_link0">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0.1"/><geometry><cylinder radius="0.07" length="0.2"/></geometry><material name="white"/></visual>
  </link>
  <link name="fr3_link1">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.06"/></geometry><material name="grey"/></visual>
  </link>
  <link name="fr3_link2">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.06"/></geometry><material name="grey"/></visual>
    <visual><origin xyz="0.0 -0.158 0.0" rpy="0.0 1.5707963267948966 -1.5707963267948966"/><geometry><cylinder radius="0.05" length="0.316"/></geometry><material name="white"/></visual>
  </link>
  <link name="fr3_link3">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.06"/></geometry><material name="grey"/></visual>
    <visual><origin xyz="0.04125 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/><geometry><cylinder radius="0.05" length="0.0825"/></geometry><material name="white"/></visual>
  </link>
  <link name="fr3_link4">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.06"/></geometry><material name="grey"/></visual>
    <visual><origin xyz="-0.04125 0.192 0.0" rpy="0.0 1.5707963267948966 1.7824231355605265"/><geometry><cylinder radius="0.05" length="0.392762"/></geometry><material name="white"/></visual>
  </link>
  <link name="fr3_link5">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.06"/></geometry><material name="grey"/></visual>
  </link>
  <link name="fr3_link6">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.06"/></geometry><material name="grey"/></visual>
    <visual><origin xyz="0.044 0.0 0.0" rpy="0.0 1.5707963267948966 0.0"/><geometry><cylinder radius="0.05" length="0.088"/></geometry><material name="white"/></visual>
  </link>
  <link name="fr3_link7">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0"/><geometry><sphere radius="0.06"/></geometry><material name="grey"/></visual>
    <visual><origin xyz="0.0 0.0 0.0535" rpy="0.0 0.0 0.0"/><geometry><cylinder radius="0.05" length="0.107"/></geometry><material name="white"/></visual>
  </link>
  <link name="fr3_link8">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
  </link>
  <joint name="fr3_joint1" type="revolute">
    <parent link="fr3_link0"/><child link="fr3_link1"/>
    <origin xyz="0.0 0.0 0.333" rpy="0.0 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.7437" upper="2.7437" effort="87.0" velocity="2.62"/>
  </joint>
  <joint name="fr3_joint2" type="revolute">
    <parent link="fr3_link1"/><child link="fr3_link2"/>
    <origin xyz="0.0 0.0 0.0" rpy="-1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-1.7837" upper="1.7837" effort="87.0" velocity="2.62"/>
  </joint>
  <joint name="fr3_joint3" type="revolute">
    <parent link="fr3_link2"/><child link="fr3_link3"/>
    <origin xyz="0.0 -0.316 0.0" rpy="1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9007" upper="2.9007" effort="87.0" velocity="2.62"/>
  </joint>
  <joint name="fr3_joint4" type="revolute">
    <parent link="fr3_link3"/><child link="fr3_link4"/>
    <origin xyz="0.0825 0.0 0.0" rpy="1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0421" upper="-0.1518" effort="87.0" velocity="2.62"/>
  </joint>
  <joint name="fr3_joint5" type="revolute">
    <parent link="fr3_link4"/><child link="fr3_link5"/>
    <origin xyz="-0.0825 0.384 0.0" rpy="-1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-2.8065" upper="2.8065" effort="12.0" velocity="5.26"/>
  </joint>
  <joint name="fr3_joint6" type="revolute">
    <parent link="fr3_link5"/><child link="fr3_link6"/>
    <origin xyz="0.0 0.0 0.0" rpy="1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="0.5445" upper="4.5169" effort="12.0" velocity="4.18"/>
  </joint>
  <joint name="fr3_joint7" type="revolute">
    <parent link="fr3_link6"/><child link="fr3_link7"/>
    <origin xyz="0.088 0.0 0.0" rpy="1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/>
    <limit lower="-3.0159" upper="3.0159" effort="12.0" velocity="5.26"/>
  </joint>
  <joint name="fr3_joint8" type="fixed">
    <parent link="fr3_link7"/><child link="fr3_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
  <link name="fr3_hand">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0.03"/><geometry><box size="0.06 0.2 0.06"/></geometry><material name="white"/></visual>
  </link>
  <joint name="fr3_hand_joint" type="fixed">
    <parent link="fr3_link8"/><child link="fr3_hand"/>
    <origin xyz="0 0 0" rpy="0 0 -0.7853981633974483"/>
  </joint>
  <link name="fr3_hand_tcp">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
  </link>
  <joint name="fr3_hand_tcp_joint" type="fixed">
    <parent link="fr3_hand"/><child link="fr3_hand_tcp"/>
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
  </joint>
  <link name="cup">
    <inertial><origin xyz="0 0 0"/><mass value="1"/><inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>
    <visual><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.04" length="0.1"/></geometry><material name="cup"/></visual>
  </link>
  <joint name="cup_joint" type="fixed">
    <parent link="fr3_hand_tcp"/><child link="cup"/>
    <origin xyz="0 0 0" rpy="3.141592653589793 0.0 0.0"/>
  </joint>
</robot>
