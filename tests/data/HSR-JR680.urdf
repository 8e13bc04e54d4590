<?xml version="1.0"?>
<!-- ROS-Industrial-style description of the HSR-JR680 preset, written by tests/data/make_ros_urdf.py -->
<robot name="HSR-JR680">
  <link name="base_link">
    <visual><geometry><mesh filename="package://robot_description/meshes/base_link.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="base_link_inertia">
    <visual><geometry><mesh filename="package://robot_description/meshes/base_link_inertia.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link_1">
    <visual><geometry><mesh filename="package://robot_description/meshes/link_1.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link_2">
    <visual><geometry><mesh filename="package://robot_description/meshes/link_2.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link_3">
    <visual><geometry><mesh filename="package://robot_description/meshes/link_3.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link_4">
    <visual><geometry><mesh filename="package://robot_description/meshes/link_4.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link_5">
    <visual><geometry><mesh filename="package://robot_description/meshes/link_5.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="link_6">
    <visual><geometry><mesh filename="package://robot_description/meshes/link_6.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="flange">
    <visual><geometry><mesh filename="package://robot_description/meshes/flange.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="tool0">
    <visual><geometry><mesh filename="package://robot_description/meshes/tool0.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="base">
    <visual><geometry><mesh filename="package://robot_description/meshes/base.dae"/></geometry></visual>
    <inertial><mass value="1.0"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial>
  </link>
  <joint name="base_link-base" type="fixed">
    <parent link="base_link"/>
    <child link="base"/>
    <origin xyz="0 0 0" rpy="0 0 3.141592653589793"/>
  </joint>
  <joint name="base_link-base_link_inertia" type="fixed">
    <parent link="base_link"/>
    <child link="base_link_inertia"/>
    <origin xyz="0 0 0" rpy="0 0 3.141592653589793"/>
  </joint>
  <joint name="link_1_joint" type="revolute">
    <parent link="base_link_inertia"/>
    <child link="link_1"/>
    <origin xyz="0 0 -0.28" rpy="0 0 1.5707963267948968"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.15"/>
  </joint>
  <joint name="link_2_joint" type="revolute">
    <parent link="link_1"/>
    <child link="link_2"/>
    <origin xyz="0.12000000000000001 -0.25 0.9535" rpy="0 0 -1.5707963267948966"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.15"/>
  </joint>
  <joint name="link_3_joint" type="revolute">
    <parent link="link_2"/>
    <child link="link_3"/>
    <origin xyz="0.9 -0.12 -7.34788079488412e-18" rpy="-3.141592653589793 1.5707963267948966 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.15"/>
  </joint>
  <joint name="link_4_joint" type="revolute">
    <parent link="link_3"/>
    <child link="link_4"/>
    <origin xyz="0.45 4.0107182672075815e-17 0.20500000000000002" rpy="6.123233995736766e-17 1.2246467991473532e-16 -3.141592653589793"/>
    <axis xyz="1 0 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.15"/>
  </joint>
  <joint name="link_5_joint" type="revolute">
    <parent link="link_4"/>
    <child link="link_5"/>
    <origin xyz="1.4802 0 9.06361096048956e-17" rpy="-1.2246467991473532e-16 -1.5707963267948963 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.15"/>
  </joint>
  <joint name="link_6_joint" type="revolute">
    <parent link="link_5"/>
    <child link="link_6"/>
    <origin xyz="-7.34788079488412e-18 7.34788079488412e-18 -0.06" rpy="-1.5707963267948966 1.5707963267948966 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.15"/>
  </joint>
  <joint name="link_6-flange" type="fixed">
    <parent link="link_6"/>
    <child link="flange"/>
    <origin xyz="0.1406 0 8.609266998005892e-18" rpy="1.5707963267948966 -6.123233995736766e-17 6.123233995736766e-17"/>
  </joint>
  <joint name="flange-tool0" type="fixed">
    <parent link="flange"/>
    <child link="tool0"/>
    <origin xyz="0 0 0" rpy="0 1.5707963267948966 0"/>
  </joint>
</robot>
