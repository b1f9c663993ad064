<?xml version="1.0"?>
<robot name="plain_box_blue">
  <link name="body">
    <inertial><mass value="0.15"/><inertia ixx="2e-4" iyy="2e-4" izz="2e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><box size="0.11 0.07 0.045"/></geometry><material name="plain"><color rgba="0.2 0.3 0.8 1"/></material></visual>
    <collision><geometry><box size="0.11 0.07 0.045"/></geometry></collision>
  </link>
</robot>
