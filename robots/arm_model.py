"""The simulated arm's kinematic model for display: the KUKA iiwa URDF of pybullet_data with
the push rod on its flange (as `robots.sim` builds it), written without importing pybullet.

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


def display_urdf(folder: str | Path, rod_length: float, rod_radius: float) -> Path:
    """Write the iiwa-with-rod URDF into `folder` (mesh paths absolute) and return its path.
    The rod (metres) is a visual cylinder on link 7, 4.5 cm past the flange face as in the
    simulator."""
    src_dir = _pybullet_data_dir() / "kuka_iiwa"
    text = (src_dir / "model.urdf").read_text()
    text = text.replace('filename="meshes/', f'filename="{src_dir}/meshes/')
    rod = f"""
  <joint name="rod_joint" type="fixed">
    <parent link="lbr_iiwa_link_7"/><child link="rod"/>
    <origin rpy="0 0 0" xyz="0 0 {0.045 + rod_length / 2:.4f}"/>
  </joint>
  <link name="rod">
    <visual><geometry><cylinder length="{rod_length}" radius="{rod_radius}"/></geometry>
      <material name="rod"><color rgba="0.2 0.2 0.2 1"/></material></visual>
  </link>
</robot>"""
    out = Path(folder) / "iiwa_rod_display.urdf"
    out.write_text(text.replace("</robot>", rod))
    return out
