<?xml version="1.0"?>
<robot name="plain_box_grey_tall">
  <link name="body">
    <inertial><mass value="0.2"/><inertia ixx="2e-4" iyy="2e-4" izz="2e-4" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><box size="0.07 0.07 0.11"/></geometry><material name="plain"><color rgba="0.6 0.6 0.6 1"/></material></visual>
    <collision><geometry><box size="0.07 0.07 0.11"/></geometry></collision>
  </link>
</robot>
