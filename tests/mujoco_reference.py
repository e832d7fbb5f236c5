"""Test helper: MuJoCo's own compile of the Panda URDF, the independent reference for FK and boxes.

Deliberately not `socdiff_jax.check.mujoco_model` (which fixes the fingers and edits the tree):
collision meshes only, nothing fused, every body kept.
"""
import pathlib
import re
import tempfile

from socdiff_jax.robot import panda


def raw_panda_model():
    """mujoco.MjModel of pybullet_data's panda.urdf as MuJoCo compiles it."""
    import mujoco

    text = panda.urdf_path().read_text().replace("package://", "")
    compiler = (
        f'<mujoco><compiler meshdir="{panda.pybullet_panda_dir()}" discardvisual="true" '
        'fusestatic="false"/></mujoco>'
    )
    text = re.sub(r"(<robot[^>]*>)", lambda m: m.group(1) + compiler, text, count=1)
    path = pathlib.Path(tempfile.mkdtemp()) / "panda.urdf"
    path.write_text(text)
    return mujoco.MjSpec.from_file(str(path)).compile()
