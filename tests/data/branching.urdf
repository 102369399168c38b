<?xml version="1.0"?>
<!-- Test fixture: a branching robot with continuous, revolute, prismatic, fixed and mimic joints, off-axis
     joint axes, and a mesh file that does not exist (kinematics must still load). -->
<robot name="branching">
  <link name="base"><visual><geometry><mesh filename="meshes/does_not_exist.stl"/></geometry></visual></link>
  <link name="torso"><collision><origin xyz="0 0 0.2"/><geometry><cylinder radius="0.1" length="0.4"/></geometry></collision></link>
  <joint name="torso_yaw" type="continuous"><parent link="base"/><child link="torso"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/></joint>
  <link name="left_upper"/>
  <joint name="left_shoulder" type="revolute"><parent link="torso"/><child link="left_upper"/><origin xyz="0 0.2 0.4" rpy="0.3 -0.2 0.1"/><axis xyz="0 0.6 0.8"/><limit lower="-2" upper="2" velocity="1.5" effort="10"/></joint>
  <link name="left_slide"><collision><geometry><sphere radius="0.03"/></geometry></collision></link>
  <joint name="left_extend" type="prismatic"><parent link="left_upper"/><child link="left_slide"/><origin xyz="0.3 0 0" rpy="0 0.5 0"/><axis xyz="1 0 0"/><limit lower="0" upper="0.25" velocity="0.2" effort="10"/></joint>
  <link name="left_tool"/>
  <joint name="left_tool_joint" type="fixed"><parent link="left_slide"/><child link="left_tool"/><origin xyz="0.05 0.01 -0.02" rpy="1.0 0 -0.4"/></joint>
  <link name="right_upper"/>
  <joint name="right_shoulder" type="revolute"><parent link="torso"/><child link="right_upper"/><origin xyz="0 -0.2 0.4" rpy="-0.3 0 0.2"/><axis xyz="1 0 0"/><limit lower="-1.5" upper="1.5" velocity="1.5" effort="10"/></joint>
  <link name="right_fore"/>
  <joint name="right_elbow" type="revolute"><parent link="right_upper"/><child link="right_fore"/><origin xyz="0.25 0 0" rpy="0 0 0.4"/><axis xyz="0 0 1"/><limit lower="-2.5" upper="0.5" velocity="1.5" effort="10"/></joint>
  <link name="gripper"><visual><geometry><mesh filename="package://missing_pkg/gripper.dae"/></geometry></visual><collision><geometry><box size="0.05 0.1 0.02"/></geometry></collision></link>
  <joint name="gripper_mount" type="fixed"><parent link="right_fore"/><child link="gripper"/><origin xyz="0.2 0 0" rpy="0 1.5707963 0"/></joint>
  <link name="finger_a"/>
  <joint name="finger_a_joint" type="revolute"><parent link="gripper"/><child link="finger_a"/><origin xyz="0 0.03 0.02"/><axis xyz="1 0 0"/><limit lower="0" upper="0.8" velocity="2" effort="1"/></joint>
  <link name="finger_b"/>
  <joint name="finger_b_joint" type="revolute"><parent link="gripper"/><child link="finger_b"/><origin xyz="0 -0.03 0.02"/><axis xyz="1 0 0"/><limit lower="-0.8" upper="0.2" velocity="2" effort="1"/><mimic joint="finger_a_joint" multiplier="-1.0" offset="0.1"/></joint>
  <link name="finger_slide"/>
  <joint name="finger_slide_joint" type="prismatic"><parent link="gripper"/><child link="finger_slide"/><origin xyz="0 0 0.04"/><axis xyz="0 0 1"/><limit lower="0" upper="0.05" velocity="0.1" effort="1"/><mimic joint="finger_a_joint" multiplier="0.05" offset="0.0"/></joint>
</robot>
