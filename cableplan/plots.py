"""PNG figures of a plan: 3D view with obstacles, and thrust, tilt, tensions against limits."""
from __future__ import annotations

import io

import numpy as np

__all__ = ["plan_figure_png"]


def _obstacle_surfaces(ax, ob):
    if ob.type == "sphere":
        u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
        c, r = np.asarray(ob.center), ob.radius
        ax.plot_surface(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v),
                        c[2] + r * np.cos(v), color="tab:red", alpha=0.3, linewidth=0)
    elif ob.type == "cylinder":
        u, z = np.mgrid[0:2 * np.pi:24j, 0:1:2j]
        z0, z1 = max(ob.z[0], -1.0), min(ob.z[1], 3.0)
        ax.plot_surface(ob.center[0] + ob.radius * np.cos(u), ob.center[1] + ob.radius * np.sin(u),
                        z0 + (z1 - z0) * z, color="tab:red", alpha=0.3, linewidth=0)
    else:
        lo, hi = np.asarray(ob.lo), np.asarray(ob.hi)
        for i in range(3):
            for side in (lo[i], hi[i]):
                j, k = [a for a in range(3) if a != i]
                A, B = np.meshgrid([lo[j], hi[j]], [lo[k], hi[k]])
                X = [None] * 3
                X[i], X[j], X[k] = np.full_like(A, side), A, B
                ax.plot_surface(*X, color="tab:red", alpha=0.25, linewidth=0)


def plan_figure_png(plan, samples: int = 400) -> bytes:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prob = plan.problem
    t = np.linspace(0, plan.duration, samples)
    S = plan.sample(t)
    fig = plt.figure(figsize=(13, 8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for ob in prob.obstacles:
        _obstacle_surfaces(ax, ob)
    for q in plan.flatmap.outputs:
        ax.plot(*S["p"][:, q - 1].T, color="tab:green", lw=1.5, label=f"output p{q}")
    for r in prob.system.robots:
        ax.plot(*S["p"][:, r.point - 1].T, lw=1.2, label=f"robot {r.name}")
    for k in np.linspace(0, samples - 1, 7).astype(int):
        P = S["p"][k]
        if prob.system.anchor is not None:
            P = np.vstack([prob.system.anchor.position, P])
        ax.plot(*P.T, color="k", lw=0.8, marker=".", ms=3, alpha=0.6)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"{prob.name}: {plan.status}")
    ax.legend(fontsize=7, loc="upper left")
    try:
        ax.set_box_aspect(np.ptp(np.vstack([S["p"].reshape(-1, 3), [[0, 0, 0]]]), axis=0) + 0.1)
    except Exception:  # pragma: no cover - older matplotlib
        pass
    ax1 = fig.add_subplot(3, 2, 2)
    for r in prob.system.robots:
        ax1.plot(t, S["robots"][r.name]["thrust"], label=r.name)
        ax1.axhline(r.thrust_max, ls="--", color="r", lw=0.8)
        if r.thrust_min > 0:
            ax1.axhline(r.thrust_min, ls=":", color="r", lw=0.8)
    ax1.set_ylabel("thrust [N]")
    ax1.legend(fontsize=7)
    ax2 = fig.add_subplot(3, 2, 4, sharex=ax1)
    for r in prob.system.robots:
        ax2.plot(t, np.degrees(S["robots"][r.name]["tilt"]), label=r.name)
        ax2.axhline(np.degrees(r.tilt_max), ls="--", color="r", lw=0.8)
    ax2.set_ylabel("tilt [deg]")
    ax3 = fig.add_subplot(3, 2, 6, sharex=ax1)
    first = 0 if prob.system.anchor is not None else 1
    for j in range(S["tension"].shape[1]):
        ax3.plot(t, S["tension"][:, j], lw=1, label=f"segment {j + first}")
    ax3.axhline(prob.tension_min, ls="--", color="r", lw=0.8, label="tension_min")
    ax3.set_ylabel("tension [N]")
    ax3.set_xlabel("t [s]")
    ax3.legend(fontsize=6, ncol=3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()
