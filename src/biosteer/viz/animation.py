"""Animations of runs: robots as discs with heading ticks and fading trails, MP4 or GIF.

The axes are drawn once on a matplotlib Agg canvas; each frame restores them and draws only
the moving artists (blitting), then the frame is piped to the ``ffmpeg`` that imageio-ffmpeg
ships (FIELD-NOTES: no system ffmpeg needed); without imageio-ffmpeg, Pillow writes a GIF.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from biosteer.viz.style import agent_colours, pyplot


def _writer(path: Path, size: tuple[int, int], fps: float) -> tuple[Any, Path]:
    try:
        import imageio_ffmpeg
    except ImportError:
        return None, path.with_suffix(".gif")
    gen = imageio_ffmpeg.write_frames(str(path.with_suffix(".mp4")), size, fps=fps,
                                      macro_block_size=1, quality=6, pix_fmt_in="rgb24")
    gen.send(None)
    return gen, path.with_suffix(".mp4")


def animate_run(ds: xr.Dataset, path: str | Path, *, fps: float = 15.0, frames: int = 90,
                trail: float = 15.0, radius: float | None = None, dpi: int = 60) -> Path:
    """Write an animation of a planar run and return its path (.mp4, or .gif as fallback).

    Parameters
    ----------
    ds : a planar result (``position``, ``tangent``; ``true_position``/``predator_position``
        used when present).
    path : output file; the suffix is set by the format written.
    fps : frames per second of the video.
    frames : number of frames, evenly spaced over the run.
    trail : s of trajectory drawn behind each robot.
    radius : m, body radius drawn (default: the run's ``body_radius`` attribute, else 0.05).
    dpi : resolution of the 5 x 5 inch frame.
    """
    plt = pyplot()
    from matplotlib.patches import Circle

    pos = (ds["true_position"] if "true_position" in ds else ds["position"]).values
    tan = ds["tangent"].values
    t = ds["time"].values
    pred = ds["predator_position"].values if "predator_position" in ds else None
    r = float(ds.attrs.get("body_radius", radius if radius is not None else 0.05))
    pts = pos.reshape(-1, 2) if pred is None else np.vstack([pos.reshape(-1, 2), pred])
    lo, hi = pts.min(axis=0) - 2 * r - 0.2, pts.max(axis=0) + 2 * r + 0.2
    fig, ax = plt.subplots(figsize=(5, 5), dpi=dpi)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    n = pos.shape[1]
    colours = agent_colours(n)
    trails = [ax.plot([], [], "-", color=c, lw=1.0)[0] for c in colours]
    ticks = [ax.plot([], [], "-", color="k", lw=1.0)[0] for _ in range(n)]
    bodies = [ax.add_patch(Circle((0, 0), r, fc=c, ec="k", alpha=0.7)) for c in colours]
    predator = ax.add_patch(Circle((0, 0), r, fc="0.2", ec="k")) if pred is not None else None
    title = ax.set_title(" ")
    fig.tight_layout()
    canvas = fig.canvas
    moving = [*trails, *ticks, *bodies, title] + ([predator] if predator is not None else [])
    for artist in moving:
        artist.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    width, height = canvas.get_width_height()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    writer, out = _writer(Path(path), (width, height), fps)
    images = []
    step = max(1, len(t) // max(frames, 1))
    span = max(1, int(trail / max(t[1] - t[0], 1e-9))) if len(t) > 1 else 1
    for k in range(0, len(t), step):
        start = max(0, k - span)
        for j in range(n):
            trails[j].set_data(pos[start:k + 1, j, 0], pos[start:k + 1, j, 1])
            bodies[j].center = (pos[k, j, 0], pos[k, j, 1])
            tip = pos[k, j] + 1.5 * r * tan[k, j]
            ticks[j].set_data([pos[k, j, 0], tip[0]], [pos[k, j, 1], tip[1]])
        if predator is not None and pred is not None:
            predator.center = (pred[k, 0], pred[k, 1])
        title.set_text(f"{ds.attrs.get('scenario_name', '')}  t = {t[k]:.1f} s")
        canvas.restore_region(background)
        for artist in moving:
            ax.draw_artist(artist)
        frame = np.asarray(canvas.buffer_rgba())[..., :3]
        if writer is not None:
            writer.send(np.ascontiguousarray(frame).tobytes())
        else:
            images.append(frame.copy())
    plt.close(fig)
    if writer is not None:
        writer.close()
    else:
        from PIL import Image

        first, *rest = (Image.fromarray(im) for im in images)
        first.save(out, save_all=True, append_images=rest, duration=int(1000 / fps), loop=0)
    return out
