<?xml version="1.0" ?>
<!-- A generic 1.5 kg quadrotor (X), PX4's generic multicopter class; mass and
     inertia as the Iris model of the PX4 Gazebo SITL (1.5 kg,
     Ixx = Iyy = 0.029125, Izz = 0.055225 kg m^2). -->
<robot name="generic_quad">
  <link name="base_link">
    <inertial>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.029125" ixy="0.0" ixz="0.0" iyy="0.029125" iyz="0.0" izz="0.055225"/>
    </inertial>
    <visual>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><box size="0.15 0.15 0.06"/></geometry>
      <material name="grey"><color rgba="0.3 0.3 0.3 1"/></material>
    </visual>
    <visual>
      <origin rpy="0 0 0.7853981634" xyz="0 0 0"/>
      <geometry><box size="0.5 0.02 0.02"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin rpy="0 0 -0.7853981634" xyz="0 0 0"/>
      <geometry><box size="0.5 0.02 0.02"/></geometry>
      <material name="grey"/>
    </visual>
    <visual>
      <origin rpy="0 0 0" xyz="0.1768 0.1768 0.03"/>
      <geometry><cylinder radius="0.12" length="0.005"/></geometry>
      <material name="red"><color rgba="0.9 0.2 0.2 0.6"/></material>
    </visual>
    <visual>
      <origin rpy="0 0 0" xyz="0.1768 -0.1768 0.03"/>
      <geometry><cylinder radius="0.12" length="0.005"/></geometry>
      <material name="red"/>
    </visual>
    <visual>
      <origin rpy="0 0 0" xyz="-0.1768 0.1768 0.03"/>
      <geometry><cylinder radius="0.12" length="0.005"/></geometry>
      <material name="blue"><color rgba="0.2 0.3 0.9 0.6"/></material>
    </visual>
    <visual>
      <origin rpy="0 0 0" xyz="-0.1768 -0.1768 0.03"/>
      <geometry><cylinder radius="0.12" length="0.005"/></geometry>
      <material name="blue"/>
    </visual>
    <collision>
      <origin rpy="0 0 0" xyz="0 0 0"/>
      <geometry><cylinder radius="0.3" length="0.1"/></geometry>
    </collision>
  </link>
</robot>
