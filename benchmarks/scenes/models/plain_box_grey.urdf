<?xml version="1.0"?>
<robot name="plain_box_grey">
  <link name="body">
    <inertial><mass value="0.15"/><inertia ixx="2e-4" iyy="2e-4" izz="2e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><box size="0.09 0.06 0.05"/></geometry><material name="plain"><color rgba="0.6 0.6 0.6 1"/></material></visual>
    <collision><geometry><box size="0.09 0.06 0.05"/></geometry></collision>
  </link>
</robot>
