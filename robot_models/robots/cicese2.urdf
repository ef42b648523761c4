<?xml version="1.0"?>
<!--
  cicese2: 2-DOF vertical direct-drive arm (CICESE, Ensenada).

  Source of every number: /work/shared/reference/robots.md (Kelly, Santibanez and Loria,
  "Control of Robot Manipulators in Joint Space", Springer 2005; torque limits from the
  SOF-PD paper, section 4.2).  This file is the ONLY place where the robot's physical
  parameters live: plant_fmu.model reads masses, centres of mass and inertias through
  pinocchio, and joint friction (<dynamics>) and torque limits (<limit effort>) with
  xml.etree at load time.

  Conventions (robots.md): z up, gravity -9.81 m/s^2 along z.  Both joints turn about the
  same horizontal axis.  The links extend along their local -z axis and the joint axis is
  (0, -1, 0), so q1 is measured from the downward vertical, q2 relative to link 1, the arm
  hangs straight down at q = 0, and the tip is at
      x = l1 sin q1 + l2 sin(q1 + q2),   z = -l1 cos q1 - l2 cos(q1 + q2).

  Joint friction: <dynamics damping="fv" friction="fc"> (viscous N m s/rad, Coulomb N m).
  Torque limits: <limit effort="tau_max"> in N m.  The velocity and position limits are
  NOT in robots.md: they are wide placeholders required by the URDF schema and are not
  enforced by the plant.

  INERTIA ASSUMPTION: robots.md gives only I1, I2 about the centre of mass about the axis
  normal to the plane of motion (here the y axis).  The moments about the other two axes
  are not published; they do not affect this planar arm.  We take every link's central
  inertia as isotropic (ixx = iyy = izz = I, no products of inertia).  This is physically
  consistent (satisfies the triangle inequalities) and is the same assumption used in
  rotradi3.urdf, where the moments about the vertical axis do matter.
-->
<robot name="cicese2">
  <!-- fixed base; the shoulder axis passes through its origin -->
  <link name="link0"/>

  <joint name="shoulder" type="revolute">
    <parent link="link0"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="150" velocity="100" lower="-6.283185307179586" upper="6.283185307179586"/>
    <dynamics damping="2.288" friction="7.17"/>
  </joint>

  <!-- link 1: m1 = 23.902 kg, lc1 = 0.091 m, I1 = 1.266 kg m^2 (carries the elbow motor) -->
  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.091" rpy="0 0 0"/>
      <mass value="23.902"/>
      <inertia ixx="1.266" ixy="0" ixz="0" iyy="1.266" iyz="0" izz="1.266"/>
    </inertial>
  </link>

  <!-- elbow axis at l1 = 0.45 m from the shoulder along link 1 -->
  <joint name="elbow" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 -0.45" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="15" velocity="100" lower="-6.283185307179586" upper="6.283185307179586"/>
    <dynamics damping="0.175" friction="1.734"/>
  </joint>

  <!-- link 2: m2 = 3.880 kg, lc2 = 0.048 m, I2 = 0.093 kg m^2 -->
  <link name="link2">
    <inertial>
      <origin xyz="0 0 -0.048" rpy="0 0 0"/>
      <mass value="3.880"/>
      <inertia ixx="0.093" ixy="0" ixz="0" iyy="0.093" iyz="0" izz="0.093"/>
    </inertial>
  </link>

  <!-- tip frame at l2 = 0.45 m from the elbow (kinematics only; a payload is attached here) -->
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="0 0 -0.45" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>
