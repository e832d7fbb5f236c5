"""The thin viser layer: put a `ViewScene` in a browser, with a waypoint slider and a play button."""
from __future__ import annotations

import threading
import time

import numpy as np

from socdiff_jax import transforms
from socdiff_jax.viewer.scene import ViewScene

#: Text shown in the side panel's first line (the browser test looks for it).
PANEL_HEADING = "socdiff view"


def _wxyz_xyz(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return transforms.rotmat_to_quat(np.asarray(T[:3, :3], np.float64)), np.asarray(T[:3, 3], np.float64)


def _segments(points: np.ndarray) -> np.ndarray:
    """(H, 3) polyline -> (H-1, 2, 3) segments (viser draws segments)."""
    return np.stack([points[:-1], points[1:]], axis=1)


def u_curve_image(u_curve: np.ndarray, start_step: int, width_px: int = 420, height_px: int = 250) -> np.ndarray:
    """(h, w, 3) uint8 plot of U_t over t (T..1, as the chain runs) with the start step s marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    T = u_curve.size
    fig, ax = plt.subplots(figsize=(width_px / 100, height_px / 100), dpi=100)
    ax.plot(np.arange(1, T + 1), u_curve, color="#1f77b4", lw=1.5, label="U_t")
    if 1 <= start_step <= T:
        ax.axvline(start_step, color="#d62728", lw=1.2, ls="--", label=f"start s = {start_step}")
    ax.set_xlim(T, 1)  # the chain runs from t = T down to 1
    ax.set_xlabel("diffusion step t")
    ax.set_ylabel("U_t")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return img


class Viewer:
    """A running viser server showing one ViewScene; `stop()` ends it."""

    def __init__(self, view: ViewScene, *, host: str = "127.0.0.1", port: int = 8080, fps: float = 10.0):
        """Start the server (returns at once; the server runs in background threads)."""
        import viser

        self.view = view
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host = host
        s = self.server.scene
        s.set_up_direction("+z")
        # Look at the Panda's workspace from behind its left shoulder, a bit above the table
        # (obstacles sit at +x, their openings face the robot).
        # look_at sits right of the robot so that the scene clears the side panel.
        self.server.initial_camera.position = (-1.15, 0.6, 1.0)
        self.server.initial_camera.look_at = (0.22, -0.2, 0.35)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        s.add_grid("/ground", width=2.0, height=2.0, cell_size=0.1, section_size=0.5)
        for b in view.boxes:
            s.add_box(b.name, color=b.color, dimensions=tuple(b.dims), wxyz=b.quat_wxyz, position=b.center,
                      opacity=None if b.opacity >= 1 else b.opacity)
        for c in view.cylinders:
            s.add_cylinder(c.name, radius=c.radius, height=c.height, color=c.color, wxyz=c.quat_wxyz,
                           position=c.center, opacity=None if c.opacity >= 1 else c.opacity)
        for p in view.paths:
            if p.points.shape[0] >= 2:
                s.add_line_segments(p.name, _segments(p.points), colors=p.color, thickness=p.width,
                                    thickness_units="screen")
        self._frames = {}
        for link in view.links:
            q, x = _wxyz_xyz(link.T_world_link[0])
            self._frames[link.link] = s.add_frame(f"/robot/{link.link}", show_axes=False, wxyz=q, position=x)
            s.add_mesh_simple(f"/robot/{link.link}/mesh", link.vertices.astype(np.float32), link.faces,
                              color=link.color)
        self._build_gui(fps)

    def _build_gui(self, fps: float) -> None:
        v, gui = self.view, self.server.gui
        lines = [f"**{PANEL_HEADING}**: {v.title}"] + [f"- {line}" for line in v.summary]
        if v.costs.size:
            lines.append(f"- K = {v.costs.size} candidates, J from {np.nanmin(v.costs):.3g} "
                         f"to {np.nanmax(v.costs):.3g} (green = low, red = high); magenta = played")
        gui.add_markdown("\n".join(lines))
        H = v.num_steps
        self.slider = gui.add_slider("waypoint", min=0, max=max(H - 1, 1), step=1, initial_value=0,
                                     disabled=H < 2)
        self.playing = gui.add_checkbox("play", initial_value=H > 1)
        self.fps = gui.add_slider("fps", min=1, max=30, step=1, initial_value=int(fps))

        @self.slider.on_update
        def _(_event) -> None:
            self.show_step(int(self.slider.value))

        if v.u_curve.size:
            gui.add_image(u_curve_image(v.u_curve, v.start_step), label=f"U_t (guidance start s = {v.start_step})",
                          format="png")
        self._stop = threading.Event()
        self._player = threading.Thread(target=self._play, daemon=True)
        self._player.start()

    def show_step(self, step: int) -> None:
        """Pose every link at waypoint `step`."""
        step = int(np.clip(step, 0, self.view.num_steps - 1))
        with self.server.atomic():
            for link in self.view.links:
                q, x = _wxyz_xyz(link.T_world_link[step])
                frame = self._frames[link.link]
                frame.wxyz, frame.position = q, x

    def _play(self) -> None:
        while not self._stop.wait(1.0 / max(float(self.fps.value), 1.0)):
            if self.playing.value and self.view.num_steps > 1:
                step = (int(self.slider.value) + 1) % self.view.num_steps
                self.slider.value = step
                self.show_step(step)

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        host = "localhost" if self.host in ("0.0.0.0", "127.0.0.1") else self.host
        return f"http://{host}:{self.port}"

    def wait(self, duration: float | None = None) -> None:
        """Block until Ctrl-C, or for `duration` seconds."""
        end = None if duration is None else time.monotonic() + duration
        while end is None or time.monotonic() < end:
            time.sleep(0.2 if end is None else max(0.0, min(0.2, end - time.monotonic())))

    def stop(self) -> None:
        """Stop the player thread and the server."""
        self._stop.set()
        self._player.join(timeout=2.0)
        self.server.stop()


def serve(view: ViewScene, *, host: str = "127.0.0.1", port: int = 8080, fps: float = 10.0) -> Viewer:
    """Start a viewer on host:port (viser moves to the next free port if taken) and return it."""
    return Viewer(view, host=host, port=port, fps=fps)
