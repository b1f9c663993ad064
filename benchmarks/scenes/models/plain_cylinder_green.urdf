<?xml version="1.0"?>
<robot name="plain_cylinder_green">
  <link name="body">
    <inertial><mass value="0.15"/><inertia ixx="2e-4" iyy="2e-4" izz="2e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><cylinder radius="0.04" length="0.07"/></geometry><material name="plain"><color rgba="0.2 0.6 0.3 1"/></material></visual>
    <collision><geometry><cylinder radius="0.04" length="0.07"/></geometry></collision>
  </link>
</robot>
