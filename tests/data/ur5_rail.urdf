<?xml version="1.0"?>
<!-- Test fixture: UR5 standard DH arm on a tilted prismatic rail. -->
<robot name="ur5_rail">
  <link name="base"/>
  <link name="carriage"><collision><geometry><box size="0.2 0.2 0.05"/></geometry></collision></link>
  <joint name="rail" type="prismatic"><parent link="base"/><child link="carriage"/><origin xyz="0.1 -0.2 0.05" rpy="0 0 0.3"/><axis xyz="0.6 0.8 0"/><limit lower="-0.5" upper="0.8" velocity="0.5" effort="100"/></joint>
  <link name="link1"><collision><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.05" length="0.1"/></geometry></collision></link>
  <joint name="shoulder_1" type="revolute"><parent link="carriage"/><child link="link1"/><origin xyz="0.0 0.0 0.02" rpy="0.0 0.0 0.7"/><axis xyz="0 0 1"/><limit lower="-6.28" upper="6.28" velocity="3.14" effort="50"/></joint>
  <link name="link2"><collision><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.05" length="0.1"/></geometry></collision></link>
  <joint name="shoulder_2" type="revolute"><parent link="link1"/><child link="link2"/><origin xyz="0.0 0.0 0.089159" rpy="1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/><limit lower="-3.14" upper="3.14" velocity="3.14" effort="50"/></joint>
  <link name="link3"><collision><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.05" length="0.1"/></geometry></collision></link>
  <joint name="shoulder_3" type="revolute"><parent link="link2"/><child link="link3"/><origin xyz="-0.425 0.0 0.0" rpy="0.0 0.0 0.0"/><axis xyz="0 0 1"/><limit lower="-3.0" upper="3.0" velocity="3.14" effort="50"/></joint>
  <link name="link4"><collision><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.05" length="0.1"/></geometry></collision></link>
  <joint name="shoulder_4" type="revolute"><parent link="link3"/><child link="link4"/><origin xyz="-0.39225 0.0 0.0" rpy="0.0 0.0 0.0"/><axis xyz="0 0 1"/><limit lower="-6.28" upper="6.28" velocity="3.14" effort="50"/></joint>
  <link name="link5"><collision><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.05" length="0.1"/></geometry></collision></link>
  <joint name="shoulder_5" type="revolute"><parent link="link4"/><child link="link5"/><origin xyz="0.0 0.0 0.10915" rpy="1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/><limit lower="-6.28" upper="6.28" velocity="3.14" effort="50"/></joint>
  <link name="link6"><collision><origin xyz="0 0 0.05"/><geometry><cylinder radius="0.05" length="0.1"/></geometry></collision></link>
  <joint name="shoulder_6" type="revolute"><parent link="link5"/><child link="link6"/><origin xyz="0.0 0.0 0.09465" rpy="-1.5707963267948966 0.0 0.0"/><axis xyz="0 0 1"/><limit lower="-6.28" upper="6.28" velocity="3.14" effort="50"/></joint>
  <link name="tool0"/>
  <joint name="tool_joint" type="fixed"><parent link="link6"/><child link="tool0"/><origin xyz="0.0 0.0 0.1323" rpy="0.0 0.0 0.0"/></joint>
</robot>
