"""Rendering of the environment (matplotlib, imported only here and only when rendering).

Draws UGVs with their links, the true centroid and the UGVs' estimates, UAVs with their
headings and recent paths, each UAV's orbit about its centroid estimate, and the UAVs whose
avoidance is active (M13) in red. The view follows the true centroid.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from recon_env.config import ReconConfig
from recon_env.core import ReconCore

TRAIL = 40  # UAV positions kept for the path drawn


class Renderer:
    """Frames of one environment (B index 0 of a core) as uint8 (H, W, 3) arrays."""

    def __init__(self, config: ReconConfig, *, human: bool = False, size_px: int = 480) -> None:
        self.config = config
        self.human = human
        dpi = 100
        if human:
            import matplotlib.pyplot as plt

            plt.ion()
            self.fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        else:
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            self.fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.1, 0.08, 0.87, 0.86))
        self.trail: deque[np.ndarray] = deque(maxlen=TRAIL)
        self.half_width = max(config.d, default=0.0) + 2.0 * config.r_d + 0.5

    def draw(
        self, core: ReconCore, avoiding: np.ndarray, trail: list[np.ndarray] | None = None
    ) -> np.ndarray:
        """Draw environment 0 of ``core``; ``trail``: recent UAV positions, each (M, 2)."""
        cfg, ax = self.config, self.ax
        pos, cen = core.ugv_pos[0], core.ugv_cen[0]
        uav, th, chat = core.uav_pos[0], core.uav_heading[0], core.chat[0]
        if trail is None:
            self.trail.append(uav.copy())
            trail = list(self.trail)
        centre = pos.mean(axis=0)
        ax.clear()
        i, j = np.nonzero(np.triu(core.adjacency[0]))
        for a, b in zip(i, j, strict=True):
            ax.plot(*np.stack((pos[a], pos[b])).T, color="0.75", lw=0.6, zorder=1)
        ax.scatter(*pos.T, s=36, c="tab:blue", zorder=3, label="UGV")
        ax.scatter(*cen.T, s=10, marker="x", c="tab:cyan", zorder=3, label="UGV estimates c_i")
        ax.scatter(*centre, s=90, marker="*", c="gold", edgecolors="k", zorder=4, label="centroid")
        if uav.shape[0]:
            ax.scatter(*chat, s=50, marker="P", c="tab:purple", zorder=4, label="UAV c_hat")
            phi = np.linspace(0, 2 * np.pi, 90)
            for d in cfg.d:
                ax.plot(chat[0] + d * np.cos(phi), chat[1] + d * np.sin(phi), ls="--",
                        lw=0.6, color="tab:purple", alpha=0.6)  # fmt: skip
            path = np.stack(trail)  # (T, M, 2)
            for m in range(uav.shape[0]):
                ax.plot(*path[:, m].T, lw=0.8, color="tab:red" if avoiding[m] else "tab:green")
            colors = np.where(avoiding, "tab:red", "tab:green")
            ax.quiver(*uav.T, np.cos(th), np.sin(th), color=colors, scale=18, width=0.006,
                      zorder=5)  # fmt: skip
        h = self.half_width
        ax.set_xlim(centre[0] - h, centre[0] + h)
        ax.set_ylim(centre[1] - h, centre[1] + h)
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"k = {int(core.k[0])}  (t = {int(core.k[0]) * cfg.T:.3f} s)", fontsize=9)
        ax.legend(loc="upper right", fontsize=6)
        self.fig.canvas.draw()
        frame = np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            import matplotlib.pyplot as plt

            plt.pause(0.001)
        return frame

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
