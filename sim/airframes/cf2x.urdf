<?xml version="1.0" ?>
<!-- Bitcraze Crazyflie 2.x in X configuration (x forward, y left, z up).
     Mass and inertia are the public figures (also used by gym-pybullet-drones):
     0.027 kg, Ixx = Iyy = 1.4e-5, Izz = 2.17e-5 kg m^2. One rigid link: the
     rotors are modelled as forces by sim.motors, not as joints. -->
<robot name="cf2x">
  <link name="base_link">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="0.027"/>
      <inertia ixx="1.4e-5" ixy="0.0" ixz="0.0" iyy="1.4e-5" iyz="0.0" izz="2.17e-5"/>
    </inertial>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><box size="0.03 0.03 0.01"/></geometry>
      <material name="grey"><color rgba="0.4 0.4 0.4 1"/></material>
    </visual>
    <visual>
      <origin rpy="0 0 0.7853981634" xyz="0 0 0"/>
      <geometry><box size="0.0794 0.005 0.004"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin rpy="0 0 -0.7853981634" xyz="0 0 0"/>
      <geometry><box size="0.0794 0.005 0.004"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin rpy="0 0 0" xyz="0.02807 0.02807 0.006"/>
      <geometry><cylinder radius="0.0231" length="0.002"/></geometry>
      <material name="red"><color rgba="0.9 0.2 0.2 0.8"/></material>
    </visual>
    <visual>
      <origin rpy="0 0 0" xyz="0.02807 -0.02807 0.006"/>
      <geometry><cylinder radius="0.0231" length="0.002"/></geometry>
      <material name="red"/>
    </visual>
    <visual>
      <origin rpy="0 0 0" xyz="-0.02807 0.02807 0.006"/>
      <geometry><cylinder radius="0.0231" length="0.002"/></geometry>
      <material name="blue"><color rgba="0.2 0.3 0.9 0.8"/></material>
    </visual>
    <visual>
      <origin rpy="0 0 0" xyz="-0.02807 -0.02807 0.006"/>
      <geometry><cylinder radius="0.0231" length="0.002"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.025"/></geometry>
    </collision>
  </link>
</robot>
