<?xml version="1.0"?>
<!-- A four-joint arm with a parallel gripper: the right finger mirrors the left
     (mimic, multiplier -1) and a knuckle turns with the left finger (12.5 rad/m, offset
     -0.2 rad): 5 coordinates, 7 links. -->
<robot name="gripper_arm">
  <link name="base">
    <inertial><origin xyz="0 0 0.05" rpy="0 0 0"/><mass value="4.0"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.02"/></inertial>
  </link>
  <link name="shoulder">
    <inertial><origin xyz="0 0 0.1" rpy="0 0 0"/><mass value="2.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.008"/></inertial>
  </link>
  <link name="upper_arm">
    <inertial><origin xyz="0.15 0 0" rpy="0 0 0"/><mass value="1.8"/>
      <inertia ixx="0.03" ixy="0" ixz="0" iyy="0.03" iyz="0" izz="0.004"/></inertial>
  </link>
  <link name="forearm">
    <inertial><origin xyz="0.12 0 0" rpy="0 0 0"/><mass value="1.2"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.003"/></inertial>
  </link>
  <link name="wrist">
    <inertial><origin xyz="0 0 0.03" rpy="0 0 0"/><mass value="0.6"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/></inertial>
  </link>
  <link name="left_finger">
    <inertial><origin xyz="0 0.01 0.03" rpy="0 0 0"/><mass value="0.08"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="5e-05"/></inertial>
  </link>
  <link name="right_finger">
    <inertial><origin xyz="0 -0.01 0.03" rpy="0 0 0"/><mass value="0.08"/>
      <inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="5e-05"/></inertial>
  </link>
  <link name="left_knuckle">
    <inertial><origin xyz="0 0.005 0.02" rpy="0 0 0"/><mass value="0.05"/>
      <inertia ixx="5e-05" ixy="0" ixz="0" iyy="5e-05" iyz="0" izz="2e-05"/></inertial>
  </link>
  <joint name="shoulder_pan" type="revolute"><parent link="base"/><child link="shoulder"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="50" velocity="3"/></joint>
  <joint name="shoulder_lift" type="revolute"><parent link="shoulder"/><child link="upper_arm"/>
    <origin xyz="0 0 0.2" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-2" upper="2" effort="50" velocity="3"/></joint>
  <joint name="elbow" type="revolute"><parent link="upper_arm"/><child link="forearm"/>
    <origin xyz="0.3 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-2.5" upper="2.5" effort="30" velocity="3"/></joint>
  <joint name="wrist_roll" type="revolute"><parent link="forearm"/><child link="wrist"/>
    <origin xyz="0.25 0 0" rpy="0 1.5708 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="10" velocity="4"/></joint>
  <joint name="left_finger_joint" type="prismatic"><parent link="wrist"/><child link="left_finger"/>
    <origin xyz="0 0.01 0.06" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="20" velocity="0.2"/></joint>
  <joint name="right_finger_joint" type="prismatic"><parent link="wrist"/><child link="right_finger"/>
    <origin xyz="0 -0.01 0.06" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-0.04" upper="0" effort="20" velocity="0.2"/>
    <mimic joint="left_finger_joint" multiplier="-1" offset="0"/></joint>
  <joint name="left_knuckle_joint" type="revolute"><parent link="left_finger"/><child link="left_knuckle"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="5" velocity="2"/>
    <mimic joint="left_finger_joint" multiplier="12.5" offset="-0.2"/></joint>
</robot>
