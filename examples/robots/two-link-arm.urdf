<?xml version="1.0"?>
<!-- two-link-arm: the planar 2-DOF arm of the seed paper's observer comparison (its Fig. 12; the
     paper gives no parameters, these are ours). Two revolute joints about parallel horizontal
     axes, so the arm moves in the vertical x-z plane of `base` (z up, gravity -z).
     Joint frames: joint1's origin turns z onto -y (rpy = pi/2 0 0), so in every link frame
     x points along the link, y is "up" in the arm's plane at q = 0 and z is the joint axis;
     positive q raises the arm. At q = 0 both links point along +x (horizontal).
     Links: thin rods l1 = l2 = 0.5 m, m1 = 2.0 kg, m2 = 1.5 kg, COM at mid-link,
     I = m l^2 / 12 about the transverse axes, axial m r^2 / 2 with r = 0.02 m.
     Limits +-pi rad, 3 rad/s, 50 Nm. `tool` is the tip of link 2 (fixed, no mass). -->
<robot name="two-link-arm">
  <link name="base"/>

  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="3.0" effort="50.0"/>
  </joint>

  <link name="link1">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.041666666666666664" iyz="0"
               izz="0.041666666666666664"/>
    </inertial>
    <visual>
      <origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.5"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.5"/></geometry>
    </collision>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="3.0" effort="50.0"/>
  </joint>

  <link name="link2">
    <inertial>
      <origin xyz="0.25 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.0003" ixy="0" ixz="0" iyy="0.03125" iyz="0" izz="0.03125"/>
    </inertial>
    <visual>
      <origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.5"/></geometry>
    </visual>
    <collision>
      <origin xyz="0.25 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder radius="0.02" length="0.5"/></geometry>
    </collision>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="link2"/>
    <child link="tool"/>
    <origin xyz="0.5 0 0" rpy="0 0 0"/>
  </joint>

  <link name="tool"/>
</robot>
