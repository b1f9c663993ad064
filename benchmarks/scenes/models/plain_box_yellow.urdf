<?xml version="1.0"?>
<robot name="plain_box_yellow">
  <link name="body">
    <inertial><mass value="0.2"/><inertia ixx="2e-4" iyy="2e-4" izz="2e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><box size="0.08 0.08 0.08"/></geometry><material name="plain"><color rgba="0.9 0.8 0.2 1"/></material></visual>
    <collision><geometry><box size="0.08 0.08 0.08"/></geometry></collision>
  </link>
</robot>
