"""The web viewer: `build_view` (pure scene description) and `serve` (the viser server)."""
from socdiff_jax.viewer.plan import plan_with_candidates
from socdiff_jax.viewer.scene import (
    COLORS,
    BoxPrim,
    CylinderPrim,
    LinkMesh,
    PathPrim,
    ViewScene,
    build_view,
    cost_colors,
    link_poses,
    robot_meshes,
)


def serve(*args, **kwargs):
    """Start the viser server for a ViewScene (see `socdiff_jax.viewer.server.serve`)."""
    from socdiff_jax.viewer import server

    return server.serve(*args, **kwargs)


__all__ = ["COLORS", "BoxPrim", "CylinderPrim", "LinkMesh", "PathPrim", "ViewScene", "build_view", "cost_colors",
           "link_poses", "plan_with_candidates", "robot_meshes", "serve"]
