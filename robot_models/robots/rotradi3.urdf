<?xml version="1.0"?>
<!--
  rotradi3: 3-DOF anthropomorphic direct-drive arm, "Rotradi-like" (BUAP, Puebla).

  The identified dynamic parameters of the real Rotradi are NOT public (robots.md).  This
  file models a Rotradi-LIKE arm, exactly as specified in /work/shared/reference/robots.md:
    - joint 1 (base) about the vertical z axis; base column 0.30 m to the shoulder axis,
      inertia 0.30 kg m^2 about z, viscous friction 1.0 N m s/rad, Coulomb friction 2.0 N m
      (ASSUMED values), torque limit 50 N m (DM-1050A, SINH paper Table 1);
    - joints 2 (shoulder) and 3 (elbow) about parallel horizontal axes, with the cicese2
      link parameters and friction, torque limits 150 and 15 N m (DM-1150A, DM-1015B);
      q2 is measured from the downward vertical, q3 relative to link 2.
  Anyone who finds the real parameters replaces the numbers in THIS file only:
  plant_fmu.model reads masses, centres of mass and inertias through pinocchio and the
  joint friction (<dynamics damping="fv" friction="fc">) and torque limits
  (<limit effort="tau_max">) with xml.etree at load time.

  Conventions: z up, gravity -9.81 m/s^2 along z.  At q = 0 the arm hangs straight down in
  the world x-z plane; the shoulder/elbow axis is (0, -1, 0) in the base frame, so in the
  arm's vertical plane (x along the plane direction, z vertical, measured from the shoulder
  axis) the tip is at x = l1 sin q2 + l2 sin(q2 + q3), z = -l1 cos q2 - l2 cos(q2 + q3).
  Velocity and position limits are not in robots.md: wide placeholders required by the
  URDF schema, not enforced by the plant.

  INERTIA ASSUMPTIONS:
    - arm links: central inertia isotropic, ixx = iyy = izz = I (the published moment
      about the axis normal to the plane), no products of inertia.  These moments enter
      the base joint's inertia (about the vertical axis); they are assumptions.
    - base column: 0.30 kg m^2 about z (robots.md).  Its mass and its moments about x and
      y have NO effect on the dynamics (the column only rotates about its own vertical
      axis, its centre of mass is on that axis); the nominal 10 kg mass and isotropic
      0.30 kg m^2 only keep the URDF physically consistent.
-->
<robot name="rotradi3">
  <!-- fixed floor; the base axis is the world z axis -->
  <link name="link0"/>

  <joint name="base" type="revolute">
    <parent link="link0"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit effort="50" velocity="100" lower="-6.283185307179586" upper="6.283185307179586"/>
    <dynamics damping="1.0" friction="2.0"/>
  </joint>

  <!-- base column, 0.30 m high, 0.30 kg m^2 about the vertical axis -->
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.30" ixy="0" ixz="0" iyy="0.30" iyz="0" izz="0.30"/>
    </inertial>
  </link>

  <!-- shoulder axis 0.30 m above the base, horizontal -->
  <joint name="shoulder" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.30" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="150" velocity="100" lower="-6.283185307179586" upper="6.283185307179586"/>
    <dynamics damping="2.288" friction="7.17"/>
  </joint>

  <!-- link 2 (cicese2 link 1): m = 23.902 kg, lc = 0.091 m, I = 1.266 kg m^2 -->
  <link name="link2">
    <inertial>
      <origin xyz="0 0 -0.091" rpy="0 0 0"/>
      <mass value="23.902"/>
      <inertia ixx="1.266" ixy="0" ixz="0" iyy="1.266" iyz="0" izz="1.266"/>
    </inertial>
  </link>

  <!-- elbow axis at l = 0.45 m from the shoulder -->
  <joint name="elbow" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 -0.45" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit effort="15" velocity="100" lower="-6.283185307179586" upper="6.283185307179586"/>
    <dynamics damping="0.175" friction="1.734"/>
  </joint>

  <!-- link 3 (cicese2 link 2): m = 3.880 kg, lc = 0.048 m, I = 0.093 kg m^2 -->
  <link name="link3">
    <inertial>
      <origin xyz="0 0 -0.048" rpy="0 0 0"/>
      <mass value="3.880"/>
      <inertia ixx="0.093" ixy="0" ixz="0" iyy="0.093" iyz="0" izz="0.093"/>
    </inertial>
  </link>

  <!-- tip frame at l = 0.45 m from the elbow; a payload is attached here -->
  <joint name="tip_joint" type="fixed">
    <parent link="link3"/>
    <child link="tip"/>
    <origin xyz="0 0 -0.45" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>
