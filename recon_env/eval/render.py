"""Rendering of the environment (matplotlib, imported only here and only when rendering).

Draws UGVs with their links, the true centroid and the UGVs' estimates, UAVs with their
headings and recent paths, each UAV's orbit about its centroid estimate, and the UAVs whose
avoidance is active (M13) in red. The view follows the true centroid: the axes are positions
relative to it [m] (the picture of world coordinates in a view centred on the centroid), and
the title gives the step and the time.

Only what changes is drawn at each frame (matplotlib's blitting): the axes, ticks, labels and
legend are drawn once into a background image, and every frame restores that image and draws
the moving artists over it, their data updated in place (no artist is created or re-plotted
after the first frame). ``human`` shows the frames in a window of an interactive backend
(TkAgg, QtAgg, ...) and warns once, at the first frame, when there is nothing to show them
on (:func:`display_problem`: a non-interactive backend such as Agg, which matplotlib picks
on a machine without ``DISPLAY`` or ``WAYLAND_DISPLAY``).
"""

from __future__ import annotations

import os
import warnings
from collections import deque
from typing import Any

import numpy as np

from recon_env.sim.config import ReconConfig
from recon_env.sim.core import ReconCore

TRAIL = 40  # UAV positions kept for the path drawn
_ORBIT_POINTS = 90


def display_problem() -> str | None:
    """Why a ``human`` window cannot be shown, or None: matplotlib's backend (``MPLBACKEND``
    or its default) is not interactive, the case of a machine without a display."""
    import matplotlib
    from matplotlib import backends

    backend = matplotlib.get_backend()
    if backend.lower() not in {b.lower() for b in backends.backend_registry.list_builtin(
        backends.BackendFilter.INTERACTIVE
    )} and not backend.startswith("module://"):  # fmt: skip
        screens = [v for v in ("DISPLAY", "WAYLAND_DISPLAY") if os.environ.get(v)]
        where = "" if screens else " (neither DISPLAY nor WAYLAND_DISPLAY is set)"
        return (
            f"render_mode='human': no display to show the frames on{where}; matplotlib's "
            f"backend {backend!r} is not interactive, so the frames are drawn and not shown. "
            "Use render_mode='rgb_array' to get them as arrays, or set MPLBACKEND to an "
            "interactive backend (TkAgg, QtAgg) on a machine with a display"
        )
    return None


def _rgb(rgba: np.ndarray) -> np.ndarray:
    """A new (H, W, 3) uint8 array of the RGB channels of ``rgba`` (channel by channel: a
    tenth of the time of ``rgba[..., :3].copy()``, whose items are 3 bytes apart of 4)."""
    out = np.empty((*rgba.shape[:2], 3), dtype=np.uint8)
    for c in range(3):
        out[..., c] = rgba[..., c]
    return out


class Renderer:
    """Frames of one environment (B index 0 of a core) as uint8 (H, W, 3) arrays.

    ``human``: a pyplot window, updated at each :meth:`draw` (blitted); otherwise an Agg
    canvas of its own. :attr:`frames` counts the frames drawn.
    """

    def __init__(self, config: ReconConfig, *, human: bool = False, size_px: int = 480) -> None:
        self.config = config
        self.human = human
        self.frames = 0
        dpi = 100
        if human:
            import matplotlib.pyplot as plt

            problem = display_problem()
            if problem is not None:
                warnings.warn(problem, UserWarning, stacklevel=3)
            self.fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.12, 0.1, 0.85, 0.84))
        self.trail: deque[np.ndarray] = deque(maxlen=TRAIL)
        self.half_width = max(config.d, default=0.0) + 2.0 * config.r_d + 0.5
        self._phi = np.linspace(0, 2 * np.pi, _ORBIT_POINTS)
        self._background: Any = None
        self._artists: list[Any] = []
        self._build()
        if human:
            self._shown = False
            self.fig.canvas.mpl_connect("draw_event", self._on_draw)

    # ------------------------------------------------------------------ artists
    def _build(self) -> None:
        """The axes (static) and every moving artist (animated: left out of full draws)."""
        from matplotlib.collections import LineCollection

        cfg, ax, h = self.config, self.ax, self.half_width
        n, m = cfg.n_ugv, cfg.n_uav
        ax.set_xlim(-h, h)
        ax.set_ylim(-h, h)
        ax.set_aspect("equal")
        ax.set_xlabel("x from the centroid [m]")
        ax.set_ylabel("y from the centroid [m]")
        self._links = LineCollection([], colors="0.75", linewidths=0.6, zorder=1)
        ax.add_collection(self._links)
        self._ugv = ax.scatter(*np.zeros((2, n)), s=36, c="tab:blue", zorder=3, label="UGV")
        self._est = ax.scatter(
            *np.zeros((2, n)), s=10, marker="x", c="tab:cyan", zorder=3, label="UGV estimates c_i"
        )
        self._centre = ax.scatter(
            [0.0], [0.0], s=90, marker="*", c="gold", edgecolors="k", zorder=4, label="centroid"
        )
        self._moving = [self._links, self._ugv, self._est]
        self._uav_artists: tuple = ()
        if m:
            chat = ax.scatter([0.0], [0.0], s=50, marker="P", c="tab:purple", zorder=4,
                              label="UAV c_hat")  # fmt: skip
            orbits = [
                ax.plot([], [], ls="--", lw=0.6, color="tab:purple", alpha=0.6)[0] for _ in cfg.d
            ]
            trails = [ax.plot([], [], lw=0.8, color="tab:green")[0] for _ in range(m)]
            arrows = ax.quiver(*np.zeros((4, m)), color=["tab:green"] * m, scale=18,
                               width=0.006, zorder=5)  # fmt: skip
            self._uav_artists = (chat, orbits, trails, arrows)
            self._moving += [chat, *orbits, *trails, arrows]
        self._moving.append(self._centre)
        ax.legend(loc="upper right", fontsize=6)
        self._title = ax.set_title("", fontsize=9)
        self._moving.append(self._title)
        for a in self._moving:
            a.set_animated(True)

    def _on_draw(self, event: Any) -> None:
        """A full draw of the window (shown, resized): grab the new background."""
        canvas = self.fig.canvas
        self._background = canvas.copy_from_bbox(self.fig.bbox)
        if self.frames:
            for a in self._moving:
                self.fig.draw_artist(a)

    def _update(self, core: Any, avoiding: np.ndarray, trail: list[np.ndarray]) -> None:
        cfg = self.config
        pos, cen = core.ugv_pos[0], core.ugv_cen[0]
        k = int(core.k[0])
        centre = pos.mean(axis=0) if pos.shape[0] else np.zeros(2)
        i, j = np.nonzero(np.triu(core.adjacency[0]))
        rel = pos - centre
        self._links.set_segments(np.stack((rel[i], rel[j]), axis=1))
        self._ugv.set_offsets(rel)
        self._est.set_offsets(cen - centre)
        if self._uav_artists:
            chat_a, orbits, trails, arrows = self._uav_artists
            uav, th = core.uav_pos[0], core.uav_heading[0]
            chat = core.chat[0] - centre
            chat_a.set_offsets(chat[None])
            for line, d in zip(orbits, cfg.d, strict=True):
                line.set_data(chat[0] + d * np.cos(self._phi), chat[1] + d * np.sin(self._phi))
            path = np.stack(trail) - centre  # (T, M, 2)
            colors = np.where(avoiding, "tab:red", "tab:green")
            for m, line in enumerate(trails):
                line.set_data(path[:, m, 0], path[:, m, 1])
                line.set_color(colors[m])
            arrows.set_offsets(uav - centre)
            arrows.set_UVC(np.cos(th), np.sin(th))
            arrows.set_color(list(colors))
        self._title.set_text(f"k = {k}  (t = {k * cfg.T:.3f} s)")

    # ------------------------------------------------------------------ frames
    def draw(
        self,
        core: ReconCore,
        avoiding: np.ndarray,
        trail: list[np.ndarray] | None = None,
        *,
        frame: bool = True,
    ) -> np.ndarray | None:
        """Draw environment 0 of ``core``; ``trail``: recent UAV positions, each (M, 2).
        Returns the frame (uint8 (H, W, 3)), or None with ``frame=False``. Once the user
        has closed a ``human`` window, nothing is drawn."""
        if trail is None:
            self.trail.append(core.uav_pos[0].copy())
            trail = list(self.trail)
        if self.human:
            import matplotlib.pyplot as plt

            if self._shown and not plt.fignum_exists(self.fig.number):
                return None  # the user closed the window: nothing more to show
            if not self._shown:
                self._shown = True
                if display_problem() is None:
                    plt.show(block=False)
        self._update(core, avoiding, trail)
        canvas = self.fig.canvas
        if self._background is None:
            canvas.draw()  # the static part once (and the draw_event grabs it in a window)
            self._background = canvas.copy_from_bbox(self.fig.bbox)
        canvas.restore_region(self._background)
        for a in self._moving:
            self.fig.draw_artist(a)
        self.frames += 1
        if self.human:
            canvas.blit(self.fig.bbox)
            canvas.flush_events()
        if not frame:
            return None
        return _rgb(np.asarray(canvas.buffer_rgba()))

    def close(self) -> None:
        if self.human:
            import matplotlib.pyplot as plt

            plt.close(self.fig)


def save_animation(frames: list[np.ndarray], path: str, fps: int = 25) -> None:
    """Write frames as a GIF (Pillow, shipped with matplotlib) or MP4 (needs ffmpeg)."""
    if not frames:
        raise ValueError("no frames to save")
    if path.lower().endswith(".gif"):
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(
            path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0
        )
        return
    if path.lower().endswith(".mp4"):
        import shutil

        if shutil.which("ffmpeg") is None:
            raise RuntimeError("writing .mp4 needs ffmpeg on PATH; write a .gif instead")
        from matplotlib.animation import FFMpegWriter
        from matplotlib.figure import Figure

        h, w = frames[0].shape[:2]
        fig = Figure(figsize=(w / 100, h / 100), dpi=100)
        ax = fig.add_axes((0, 0, 1, 1))
        ax.axis("off")
        im = ax.imshow(frames[0])
        writer = FFMpegWriter(fps=fps)
        with writer.saving(fig, path, dpi=100):
            for f in frames:
                im.set_data(f)
                writer.grab_frame()
        return
    raise ValueError(f"unknown animation format of {path!r}: use .gif or .mp4")
