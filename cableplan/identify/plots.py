"""RESULT.png of the identification: measured vs fitted motion of every inner point."""
from __future__ import annotations

import numpy as np

from ..export.files import atomic_write_bytes
from .results import IdentificationResult

__all__ = ["plot_result"]


def plot_result(path, result: IdentificationResult) -> None:
    """PNG: measured vs fitted x, y, z of every inner point and the position error over time."""
    import io

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.t
    n = result.n
    ni = n - 2
    meas = result.measured[:, 1:-1]
    fit = result.fitted
    fig, axes = plt.subplots(ni, 4, figsize=(15, 2.2 * ni + 0.8), sharex=True, squeeze=False)
    for i in range(ni):
        for a in range(3):
            ax = axes[i, a]
            ax.plot(t, meas[:, i, a], color="0.55", lw=1.6, label="measured")
            ax.plot(t, fit[:, i, a], color="tab:blue", lw=0.6, label="fitted")
            ax.set_ylabel(f"p{i + 2} {'xyz'[a]} [m]")
        e = np.linalg.norm(fit[:, i] - meas[:, i], axis=-1)
        ax = axes[i, 3]
        ax.plot(t, e, color="tab:red", lw=0.6)
        ax.axhline(result.fit_error[i], color="tab:red", ls="--", lw=0.8)
        ax.set_ylabel(f"|error| p{i + 2} [m]")
    axes[0, 0].legend(loc="upper right", fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    k = ", ".join(f"{v:.3g}" for v in result.stiffness)
    c = (f"{result.damping:.3g}" if np.ndim(result.damping) == 0 else
         ", ".join(f"{v:.3g}" for v in result.damping))
    fig.suptitle(f"identified k = [{k}] N/m, c = {c} N s/m; mean error "
                 f"{np.mean(result.fit_error) * 1e3:.2f} mm (window "
                 f"{result.options['window']} s)", fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
