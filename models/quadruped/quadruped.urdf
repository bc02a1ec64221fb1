<?xml version="1.0"?>
<!-- A 12-joint quadruped written for gruppo as plain URDF: a box trunk and four legs of
     hip (abduction about x), thigh (flexion about y) and calf (knee about y), with primitive
     geometry. The head is a mesh referenced through package:// to exercise path resolution.
     The <gazebo> and <transmission> elements are there because real URDFs carry them. -->
<robot name="quadruped">
  <material name="body"><color rgba="0.25 0.35 0.55 1"/></material>
  <material name="leg"><color rgba="0.8 0.6 0.3 1"/></material>
  <link name="trunk">
    <inertial><origin xyz="0 0 0"/><mass value="6.0"/><inertia ixx="0.02920" ixy="0" ixz="0" iyy="0.13000" iyz="0" izz="0.14920"/></inertial>
    <visual><geometry><box size="0.5 0.22 0.1"/></geometry><material name="body"/></visual>
    <visual><origin xyz="0.27 0 0.03"/><geometry><mesh filename="package://quadruped/meshes/head.stl" scale="1 1 1"/></geometry><material name="body"/></visual>
    <collision><geometry><box size="0.5 0.22 0.1"/></geometry></collision>
  </link>
  <link name="imu_link"/>
  <joint name="imu_joint" type="fixed"><parent link="trunk"/><child link="imu_link"/><origin xyz="0 0 0.02"/></joint>
  <link name="fl_hip">
    <inertial><origin xyz="0 0.03 0"/><mass value="0.5"/><inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0004"/></inertial>
    <visual><origin xyz="0 0.03 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.04" length="0.05"/></geometry><material name="leg"/></visual>
  </link>
  <joint name="fl_hip_joint" type="revolute"><parent link="trunk"/><child link="fl_hip"/><origin xyz="0.22 0.1 0"/><axis xyz="1 0 0"/><limit lower="-0.8" upper="0.8" effort="20" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <link name="fl_thigh">
    <inertial><origin xyz="0 0 -0.1"/><mass value="1.0"/><inertia ixx="0.00347" ixy="0" ixz="0" iyy="0.00347" iyz="0" izz="0.00027"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.04 0.2"/></geometry><material name="leg"/></visual>
    <collision><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.04 0.2"/></geometry></collision>
  </link>
  <joint name="fl_thigh_joint" type="revolute"><parent link="fl_hip"/><child link="fl_thigh"/><origin xyz="0 0.06 0"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="25" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <link name="fl_calf">
    <inertial><origin xyz="0 0 -0.1"/><mass value="0.3"/><inertia ixx="0.00102" ixy="0" ixz="0" iyy="0.00102" iyz="0" izz="0.00005"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><cylinder radius="0.015" length="0.2"/></geometry><material name="leg"/></visual>
    <collision><origin xyz="0 0 -0.1"/><geometry><cylinder radius="0.015" length="0.2"/></geometry></collision>
    <collision><origin xyz="0 0 -0.2"/><geometry><sphere radius="0.025"/></geometry></collision>
  </link>
  <joint name="fl_calf_joint" type="revolute"><parent link="fl_thigh"/><child link="fl_calf"/><origin xyz="0 0 -0.2"/><axis xyz="0 1 0"/><limit lower="-2.6" upper="0.0" effort="30" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <transmission name="fl_calf_tran"><type>transmission_interface/SimpleTransmission</type><joint name="fl_calf_joint"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="fl_calf_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <link name="fr_hip">
    <inertial><origin xyz="0 -0.03 0"/><mass value="0.5"/><inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0004"/></inertial>
    <visual><origin xyz="0 -0.03 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.04" length="0.05"/></geometry><material name="leg"/></visual>
  </link>
  <joint name="fr_hip_joint" type="revolute"><parent link="trunk"/><child link="fr_hip"/><origin xyz="0.22 -0.1 0"/><axis xyz="1 0 0"/><limit lower="-0.8" upper="0.8" effort="20" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <link name="fr_thigh">
    <inertial><origin xyz="0 0 -0.1"/><mass value="1.0"/><inertia ixx="0.00347" ixy="0" ixz="0" iyy="0.00347" iyz="0" izz="0.00027"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.04 0.2"/></geometry><material name="leg"/></visual>
    <collision><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.04 0.2"/></geometry></collision>
  </link>
  <joint name="fr_thigh_joint" type="revolute"><parent link="fr_hip"/><child link="fr_thigh"/><origin xyz="0 -0.06 0"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="25" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <link name="fr_calf">
    <inertial><origin xyz="0 0 -0.1"/><mass value="0.3"/><inertia ixx="0.00102" ixy="0" ixz="0" iyy="0.00102" iyz="0" izz="0.00005"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><cylinder radius="0.015" length="0.2"/></geometry><material name="leg"/></visual>
    <collision><origin xyz="0 0 -0.1"/><geometry><cylinder radius="0.015" length="0.2"/></geometry></collision>
    <collision><origin xyz="0 0 -0.2"/><geometry><sphere radius="0.025"/></geometry></collision>
  </link>
  <joint name="fr_calf_joint" type="revolute"><parent link="fr_thigh"/><child link="fr_calf"/><origin xyz="0 0 -0.2"/><axis xyz="0 1 0"/><limit lower="-2.6" upper="0.0" effort="30" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <transmission name="fr_calf_tran"><type>transmission_interface/SimpleTransmission</type><joint name="fr_calf_joint"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="fr_calf_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <link name="hl_hip">
    <inertial><origin xyz="0 0.03 0"/><mass value="0.5"/><inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0004"/></inertial>
    <visual><origin xyz="0 0.03 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.04" length="0.05"/></geometry><material name="leg"/></visual>
  </link>
  <joint name="hl_hip_joint" type="revolute"><parent link="trunk"/><child link="hl_hip"/><origin xyz="-0.22 0.1 0"/><axis xyz="1 0 0"/><limit lower="-0.8" upper="0.8" effort="20" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <link name="hl_thigh">
    <inertial><origin xyz="0 0 -0.1"/><mass value="1.0"/><inertia ixx="0.00347" ixy="0" ixz="0" iyy="0.00347" iyz="0" izz="0.00027"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.04 0.2"/></geometry><material name="leg"/></visual>
    <collision><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.04 0.2"/></geometry></collision>
  </link>
  <joint name="hl_thigh_joint" type="revolute"><parent link="hl_hip"/><child link="hl_thigh"/><origin xyz="0 0.06 0"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="25" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <link name="hl_calf">
    <inertial><origin xyz="0 0 -0.1"/><mass value="0.3"/><inertia ixx="0.00102" ixy="0" ixz="0" iyy="0.00102" iyz="0" izz="0.00005"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><cylinder radius="0.015" length="0.2"/></geometry><material name="leg"/></visual>
    <collision><origin xyz="0 0 -0.1"/><geometry><cylinder radius="0.015" length="0.2"/></geometry></collision>
    <collision><origin xyz="0 0 -0.2"/><geometry><sphere radius="0.025"/></geometry></collision>
  </link>
  <joint name="hl_calf_joint" type="revolute"><parent link="hl_thigh"/><child link="hl_calf"/><origin xyz="0 0 -0.2"/><axis xyz="0 1 0"/><limit lower="-2.6" upper="0.0" effort="30" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <transmission name="hl_calf_tran"><type>transmission_interface/SimpleTransmission</type><joint name="hl_calf_joint"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="hl_calf_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <link name="hr_hip">
    <inertial><origin xyz="0 -0.03 0"/><mass value="0.5"/><inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0004"/></inertial>
    <visual><origin xyz="0 -0.03 0" rpy="1.5708 0 0"/><geometry><cylinder radius="0.04" length="0.05"/></geometry><material name="leg"/></visual>
  </link>
  <joint name="hr_hip_joint" type="revolute"><parent link="trunk"/><child link="hr_hip"/><origin xyz="-0.22 -0.1 0"/><axis xyz="1 0 0"/><limit lower="-0.8" upper="0.8" effort="20" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <link name="hr_thigh">
    <inertial><origin xyz="0 0 -0.1"/><mass value="1.0"/><inertia ixx="0.00347" ixy="0" ixz="0" iyy="0.00347" iyz="0" izz="0.00027"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.04 0.2"/></geometry><material name="leg"/></visual>
    <collision><origin xyz="0 0 -0.1"/><geometry><box size="0.04 0.04 0.2"/></geometry></collision>
  </link>
  <joint name="hr_thigh_joint" type="revolute"><parent link="hr_hip"/><child link="hr_thigh"/><origin xyz="0 -0.06 0"/><axis xyz="0 1 0"/><limit lower="-1.5" upper="1.5" effort="25" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <link name="hr_calf">
    <inertial><origin xyz="0 0 -0.1"/><mass value="0.3"/><inertia ixx="0.00102" ixy="0" ixz="0" iyy="0.00102" iyz="0" izz="0.00005"/></inertial>
    <visual><origin xyz="0 0 -0.1"/><geometry><cylinder radius="0.015" length="0.2"/></geometry><material name="leg"/></visual>
    <collision><origin xyz="0 0 -0.1"/><geometry><cylinder radius="0.015" length="0.2"/></geometry></collision>
    <collision><origin xyz="0 0 -0.2"/><geometry><sphere radius="0.025"/></geometry></collision>
  </link>
  <joint name="hr_calf_joint" type="revolute"><parent link="hr_thigh"/><child link="hr_calf"/><origin xyz="0 0 -0.2"/><axis xyz="0 1 0"/><limit lower="-2.6" upper="0.0" effort="30" velocity="20"/><dynamics damping="0.1" friction="0.0"/></joint>
  <transmission name="hr_calf_tran"><type>transmission_interface/SimpleTransmission</type><joint name="hr_calf_joint"><hardwareInterface>EffortJointInterface</hardwareInterface></joint><actuator name="hr_calf_motor"><mechanicalReduction>1</mechanicalReduction></actuator></transmission>
  <gazebo><plugin name="gazebo_ros_control" filename="libgazebo_ros_control.so"/></gazebo>
</robot>
