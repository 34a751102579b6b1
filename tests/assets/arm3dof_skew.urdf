<?xml version="1.0"?>
<!--
  torch_aif test body for the body-scaling rule (torch_aif/experiments/scaling.py): a 3-DOF arm
  with non-parallel joint axes and masses, inertias, limits and effort limits unlike the default
  2-DOF arm. Our own file; no camera link (build a fixed camera for it).

  * j1 "waist": yaw about the world z axis, base at 0.4 m. Link 1: a 0.25 m column, 2.5 kg.
  * j2 "shoulder": pitch about y at the top of the column; upper arm 0.45 m along +x, 2.0 kg
    (gravity needs up to ~6 N m at the shoulder with the forearm; effort 40 N m).
  * j3 "elbow": axis tilted 45 deg between y and z of the upper arm's frame (rpy roll 0.785),
    so the forearm (0.35 m along +x, 0.6 kg, plus 0.2 kg tool) moves out of the shoulder's plane.
  * limits: waist +-2.5, shoulder -1.2..1.2, elbow -2.0..2.0 rad; effort 30 / 40 / 10 N m;
    damping 0.2 / 0.2 / 0.05 N m s / rad. Inertias: uniform rods / cylinders.
-->
<robot name="arm3dof_skew">
  <link name="base_link"/>

  <joint name="waist" type="revolute">
    <parent link="base_link"/><child link="column"/>
    <origin xyz="0 0 0.4" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="30.0" velocity="3.0"/>
    <dynamics damping="0.2"/>
  </joint>
  <link name="column">
    <!-- cylinder r = 0.05 m, L = 0.25 m along z, centre 0.125 m up -->
    <inertial>
      <origin xyz="0 0 0.125" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.01458" ixy="0" ixz="0" iyy="0.01458" iyz="0" izz="0.003125"/>
    </inertial>
  </link>

  <joint name="shoulder" type="revolute">
    <parent link="column"/><child link="upper_arm"/>
    <origin xyz="0 0 0.25" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.2" upper="1.2" effort="40.0" velocity="3.0"/>
    <dynamics damping="0.2"/>
  </joint>
  <link name="upper_arm">
    <!-- rod 0.45 m along x: I = m L^2 / 12 = 0.03375 about y, z; r = 0.04 m: m r^2 / 2 about x -->
    <inertial>
      <origin xyz="0.225 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="0.0016" ixy="0" ixz="0" iyy="0.03375" iyz="0" izz="0.03375"/>
    </inertial>
  </link>

  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/><child link="forearm"/>
    <origin xyz="0.45 0 0" rpy="0.785398 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="10.0" velocity="4.0"/>
    <dynamics damping="0.05"/>
  </joint>
  <link name="forearm">
    <!-- rod 0.35 m along x, 0.6 kg: I = 0.006125 about y, z; r = 0.03 m about x -->
    <inertial>
      <origin xyz="0.175 0 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.00027" ixy="0" ixz="0" iyy="0.006125" iyz="0" izz="0.006125"/>
    </inertial>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="forearm"/><child link="tool"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool">
    <!-- a 0.2 kg tool, a small sphere r = 0.03 m -->
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.2"/>
      <inertia ixx="0.000072" ixy="0" ixz="0" iyy="0.000072" iyz="0" izz="0.000072"/>
    </inertial>
  </link>
</robot>
