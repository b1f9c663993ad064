"""The simulated arm's model: the KUKA iiwa URDF of pybullet_data with the push rod on its
flange, written without importing pybullet (`robots.sim` loads it, the 3-D view draws it).

Frames: the URDF's base link is the arm's base (`PartsView.T_robot_base` places it in the
robot frame); joint names are those of pybullet_data's `kuka_iiwa/model.urdf`
(lbr_iiwa_joint_1..7), angles in radians.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path


def _pybullet_data_dir() -> Path:
    spec = importlib.util.find_spec("pybullet_data")
    if spec is None or spec.origin is None:
        raise FileNotFoundError("pybullet_data is not installed: the arm model is not available")
    return Path(spec.origin).parent


def iiwa_rod_urdf(folder: str | Path, rod_length: float, rod_radius: float) -> Path:
    """Write the iiwa URDF of pybullet_data with the push rod (metres; on link 7, 4.5 cm past
    the flange face) and a rod-tip frame into `folder` (mesh paths absolute) and return its
    path: the one model the simulator loads and the 3-D view draws."""
    src_dir = _pybullet_data_dir() / "kuka_iiwa"
    text = (src_dir / "model.urdf").read_text()
    text = text.replace('filename="meshes/', f'filename="{src_dir}/meshes/')
    extra = f"""
  <joint name="rod_joint" type="fixed">
    <parent link="lbr_iiwa_link_7"/><child link="rod"/>
    <origin rpy="0 0 0" xyz="0 0 {0.045 + rod_length / 2:.4f}"/>
  </joint>
  <link name="rod">
    <inertial><origin xyz="0 0 0"/><mass value="0.1"/>
      <inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0" izz="1e-5"/></inertial>
    <visual><geometry><cylinder length="{rod_length}" radius="{rod_radius}"/></geometry>
      <material name="rod"><color rgba="0.2 0.2 0.2 1"/></material></visual>
    <collision><geometry><cylinder length="{rod_length}" radius="{rod_radius}"/></geometry>
    </collision>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="rod"/><child link="rod_tip"/>
    <origin rpy="0 0 0" xyz="0 0 {rod_length / 2:.4f}"/>
  </joint>
  <link name="rod_tip">
    <inertial><origin xyz="0 0 0"/><mass value="0.001"/>
      <inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
</robot>"""
    out = Path(folder) / "iiwa_rod.urdf"
    out.write_text(text.replace("</robot>", extra))
    return out
