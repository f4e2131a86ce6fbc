"""Figures of a simulated run (matplotlib, Agg backend) and an optional GIF animation."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_outputs", "plot_errors", "plot_forces", "animate"]


def _plt():
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    return plt


def _mark(ax, res):
    ax.axvline(res.duration, color="0.6", lw=0.8, ls=":")
    if res.diverged and res.t_diverged is not None:
        ax.axvline(res.t_diverged, color="r", lw=1.0, ls="--")


def plot_outputs(res, path):
    """Flat output points: simulated (solid) vs planned (dashed), x, y, z over time."""
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for a, q in enumerate(res.outputs):
        c = colors[a % len(colors)]
        for d, ax in enumerate(axes):
            ax.plot(res.t, res.P[:, q - 1, d], color=c, lw=1.2, label=f"p{q} simulated")
            ax.plot(res.t, res.y_ref[:, a, d], color=c, lw=1.0, ls="--", label=f"p{q} planned")
    for d, ax in enumerate(axes):
        ax.set_ylabel(f"{'xyz'[d]} [m]")
        ax.grid(alpha=0.3)
        _mark(ax, res)
    axes[0].legend(fontsize=8, ncol=2)
    axes[-1].set_xlabel("t [s]")
    fb = res.settings.get("feedback", "none")
    fig.suptitle(f"flat outputs vs plan (feedback: {fb})")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_errors(res, path):
    """Output and robot position errors (norm) over time, in mm."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    e = np.linalg.norm(res.output_error, axis=-1) * 1e3
    for a, q in enumerate(res.outputs):
        axes[0].plot(res.t, e[:, a], lw=1.1, label=f"|p{q} - p{q},plan|")
    if np.any(res.correction):
        c = np.linalg.norm(res.correction, axis=-1) * 1e3
        for a, q in enumerate(res.outputs):
            axes[0].plot(res.t, c[:, a], lw=0.8, ls="--", label=f"|correction p{q}|")
    axes[0].set_ylabel("output error [mm]")
    er = np.linalg.norm(res.robot_error, axis=-1) * 1e3
    for j, nm in enumerate(res.robot_names):
        axes[1].plot(res.t, er[:, j], lw=1.1, label=f"{nm} vs plan")
    axes[1].set_ylabel("robot error [mm]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        _mark(ax, res)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_forces(res, path):
    """Segment tensions and robot thrusts over time (thrust limits dashed)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    first = 0 if res.system.anchor is not None else 1
    for s in range(res.tension.shape[1]):
        axes[0].plot(res.t, res.tension[:, s], lw=1.0, label=f"segment {s + first}")
    axes[0].axhline(0.0, color="k", lw=0.6)
    axes[0].set_ylabel("tension [N]")
    for j, r in enumerate(res.system.robots):
        line, = axes[1].plot(res.t, res.thrust[:, j], lw=1.1, label=f"{r.name} thrust")
        axes[1].axhline(r.thrust_max, color=line.get_color(), lw=0.7, ls="--")
        if r.thrust_min > 0:
            axes[1].axhline(r.thrust_min, color=line.get_color(), lw=0.7, ls=":")
    axes[1].set_ylabel("thrust [N]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
        _mark(ax, res)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def animate(res, path, fps: int = 12, max_frames: int = 240, speed: float = 1.0,
            dpi: int = 80):
    """GIF of side (x-z) and top (x-y) views: cable, robots (squares), planned outputs (x).

    Frames are drawn by blitting the moving artists over a static background (fast), then
    written with Pillow (matplotlib's own dependency), one colour palette for all frames.
    """
    plt = _plt()
    from PIL import Image
    T = float(res.t[-1])
    nframes = int(min(max_frames, max(2, T / speed * fps)))
    times = np.linspace(0.0, T, nframes)
    idx = np.searchsorted(res.t, times).clip(0, len(res.t) - 1)
    P = res.P
    rp = [r.point - 1 for r in res.system.robots]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(9, 4), dpi=dpi)
    finite = P[np.all(np.isfinite(P), axis=(1, 2))]
    lo, hi = finite.min(axis=(0, 1)), finite.max(axis=(0, 1))
    span = max(float(np.max(hi - lo)), 0.2) * 0.55
    mid = 0.5 * (lo + hi)
    artists = []
    for ax, (i, j), lab in ((a1, (0, 2), ("x [m]", "z [m]")), (a2, (0, 1), ("x [m]", "y [m]"))):
        ax.set_xlim(mid[i] - span, mid[i] + span)
        ax.set_ylim(mid[j] - span, mid[j] + span)
        ax.set_aspect("equal")
        ax.set_xlabel(lab[0])
        ax.set_ylabel(lab[1])
        ax.grid(alpha=0.3)
        cable, = ax.plot([], [], "-o", ms=3, color="C0", animated=True)
        robots, = ax.plot([], [], "s", ms=7, color="C3", animated=True)
        plan, = ax.plot([], [], "x", ms=8, color="k", animated=True)
        artists.append((ax, cable, robots, plan, i, j))
    stamp = a1.text(0.02, 0.95, "", transform=a1.transAxes, animated=True)
    fig.suptitle(f"simulation (feedback: {res.settings.get('feedback', 'none')}); "
                 "x: planned outputs")
    fig.tight_layout()
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    frames = []
    palette = None
    for k in idx:
        fig.canvas.restore_region(background)
        for ax, cable, robots, plan, i, j in artists:
            cable.set_data(P[k, :, i], P[k, :, j])
            robots.set_data(P[k, rp, i], P[k, rp, j])
            plan.set_data(res.y_ref[k, :, i], res.y_ref[k, :, j])
            for a in (cable, robots, plan):
                ax.draw_artist(a)
        stamp.set_text(f"t = {res.t[k]:.2f} s")
        a1.draw_artist(stamp)
        fig.canvas.blit(fig.bbox)
        rgb = Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
        if palette is None:
            palette = rgb.quantize(colors=64)
        frames.append(rgb.quantize(palette=palette))
    plt.close(fig)
    frames[0].save(str(Path(path)), save_all=True, append_images=frames[1:],
                   duration=int(round(1000 / fps)), loop=0)
