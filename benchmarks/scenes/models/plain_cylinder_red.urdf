<?xml version="1.0"?>
<robot name="plain_cylinder_red">
  <link name="body">
    <inertial><mass value="0.15"/><inertia ixx="2e-4" iyy="2e-4" izz="2e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><cylinder radius="0.03" length="0.12"/></geometry><material name="plain"><color rgba="0.8 0.15 0.1 1"/></material></visual>
    <collision><geometry><cylinder radius="0.03" length="0.12"/></geometry></collision>
  </link>
</robot>
