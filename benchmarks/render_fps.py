"""Frames per second of ``ReconParallelEnv`` rendering on the paper preset (7 UGVs, 4 UAVs).

Run as ``python benchmarks/render_fps.py [MODE] [STEPS]`` (MODE ``rgb_array``, the default,
or ``human``). ``rgb_array``: ``env.render()`` after every step, on the environment's own Agg
canvas. ``human``: ``step()`` draws every step itself, on the backend matplotlib picks (Agg
on a machine without a display: warned, drawn and not shown; ``MPLBACKEND=TkAgg xvfb-run -a
python benchmarks/render_fps.py human`` draws into a real window on a virtual display).

Five warm-up steps (the figure and its first full draw) are not timed. The same steps without
rendering are timed too; reported: wall time per step with rendering, without, the frames per
second of the drawing alone (wall time), and the process's CPU time per step (what a frame
costs on a free core; on shared cores the wall time waits for the CPU). docs/environments.md
(Rendering) has the figures before and after the blitted renderer.
"""

from __future__ import annotations

import sys
import time
import warnings

import matplotlib

import recon_env


def run(render_mode: str | None, steps: int) -> tuple[float, float]:
    """(wall, CPU) seconds of ``steps`` steps (and frames) after a warm-up."""
    env = recon_env.ReconParallelEnv(learners=(), render_mode=render_mode)
    env.reset(seed=0)
    for _ in range(5):
        env.step({})
        if render_mode == "rgb_array":
            env.render()
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        env.step({})
        if render_mode == "rgb_array":
            env.render()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    env.close()
    return wall, cpu


def main(argv: list[str]) -> None:
    mode = argv[0] if argv else "rgb_array"
    steps = int(argv[1]) if len(argv) > 1 else 200
    if mode not in ("rgb_array", "human"):
        raise SystemExit(f"render_fps: MODE must be rgb_array or human, got {mode!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the no-display warning of a headless human run
        base, _ = run(None, steps)
        wall, cpu = run(mode, steps)
    print(
        f"{mode} backend={matplotlib.get_backend()}: {steps} steps, {wall / steps * 1e3:.1f} "
        f"ms/step with rendering, {base / steps * 1e3:.2f} ms/step without: "
        f"{steps / (wall - base):.1f} frames/s of drawing alone; CPU {cpu / steps * 1e3:.1f} "
        "ms/step"
    )


if __name__ == "__main__":
    main(sys.argv[1:])
