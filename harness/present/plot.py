"""One PNG per run: where the end effector went, how far off it was, what torques it took.

Panels: the reference and actual end-effector paths projected on the two axes
the reference moves along most (a 3-D plot hides more than it shows on paper);
the EE error over run time with disturbance onsets marked; the applied joint
torques (state ``effort``) over run time. Everything comes from the log.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on CI machines or over ssh
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from harness.contract import vocabulary as vocab  # noqa: E402
from harness.evaluate.metrics import ee_errors  # noqa: E402
from harness.log.reader import RunLog  # noqa: E402

_AXES = "xyz"


def _title(log: RunLog) -> str:
    run = log.metadata.get("run", {})
    bits = [run.get("scenario") or log.path.parent.name or log.path.stem]
    for key in ("robot", "plant", "clock", "seed"):
        if key in run:
            bits.append(f"{key} {run[key]}")
    return ", ".join(bits)


def plot_run(log: RunLog, robot, out_png: str | Path) -> Path:
    out_png = Path(out_png)
    si, ri, actual, err = ee_errors(log, robot)
    st = log.states
    t0 = int(st.stamp_ns.min()) if len(st) else 0

    # fixed margins, not a layout engine: constrained layout took 40 % of a plot's time (one per run in a suite)
    fig = plt.figure(figsize=(13, 8.5))
    grid = fig.add_gridspec(2, 2, width_ratios=[1, 1.5], left=0.07, right=0.985, bottom=0.07, top=0.92,
                            wspace=0.2, hspace=0.16)
    ax_path = fig.add_subplot(grid[:, 0])
    ax_err = fig.add_subplot(grid[0, 1])
    ax_tau = fig.add_subplot(grid[1, 1], sharex=ax_err)
    fig.suptitle(_title(log))

    # -- path: the two axes along which the reference varies most
    ref = log.references.ee[ri] if len(ri) else np.zeros((0, 3))
    if len(ref):
        spread = np.ptp(np.vstack([ref, actual]), axis=0)
        a, b = sorted(np.argsort(spread)[-2:])
        ax_path.plot(ref[:, a], ref[:, b], "--", color="0.35", lw=1.5, label="reference")
        ax_path.plot(actual[:, a], actual[:, b], color="tab:blue", lw=1.2, label="actual")
        ax_path.plot(actual[0, a], actual[0, b], "o", color="tab:green", ms=6, label="start")
        ax_path.set_xlabel(f"{_AXES[a]} (m)")
        ax_path.set_ylabel(f"{_AXES[b]} (m)")
        ax_path.set_aspect("equal", adjustable="datalim")
        ax_path.legend(loc="best", fontsize=9)
    else:
        ax_path.text(0.5, 0.5, "no states paired with references", ha="center", transform=ax_path.transAxes)
    ax_path.set_title("end-effector path", y=1.0)
    ax_path.grid(alpha=0.3)

    # -- EE error over run time
    t_pair = (st.stamp_ns[si] - t0) / 1e9 if len(si) else np.zeros(0)
    ax_err.plot(t_pair, err * 1e3, color="tab:red", lw=1.0)
    if err.size:
        rmse = float(np.sqrt(np.mean(err**2)))
        ax_err.axhline(rmse * 1e3, color="tab:red", ls=":", lw=1, label=f"RMSE {rmse * 1e3:.2f} mm")
    onsets = [(e.stamp_ns - t0) / 1e9 for _, _, e in log.events if e.kind == vocab.DISTURBANCE_ONSET]
    for i, t in enumerate(onsets):
        ax_err.axvline(t, color="tab:purple", ls="--", lw=1, label="disturbance onset" if i == 0 else None)
    for i, (_, _, e) in enumerate(ev for ev in log.events if ev[2].severity == vocab.ERROR):
        ax_err.axvline((e.stamp_ns - t0) / 1e9, color="black", lw=1.5, label="error event" if i == 0 else None)
    ax_err.set_ylabel("EE error (mm)")
    ax_err.set_title("end-effector error", y=1.0)
    ax_err.set_ylim(bottom=0)
    ax_err.grid(alpha=0.3)
    if ax_err.get_legend_handles_labels()[0]:
        ax_err.legend(loc="best", fontsize=9)
    plt.setp(ax_err.get_xticklabels(), visible=False)

    # -- applied torques
    t_state = (st.stamp_ns - t0) / 1e9
    names = st.names or tuple(f"joint {j + 1}" for j in range(st.effort.shape[1] if st.effort.ndim == 2 else 0))
    if st.effort.size:
        for j in range(st.effort.shape[1]):
            ax_tau.plot(t_state, st.effort[:, j], lw=1.0, label=names[j] if j < len(names) else f"joint {j + 1}")
        ax_tau.legend(loc="upper right", fontsize=8, ncol=min(4, st.effort.shape[1]))
    for t in onsets:
        ax_tau.axvline(t, color="tab:purple", ls="--", lw=1)
    ax_tau.set_xlabel("run time (s)")
    ax_tau.set_ylabel("torque (Nm)")
    ax_tau.set_title("applied joint torques", y=1.0)
    ax_tau.grid(alpha=0.3)

    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=110, pil_kwargs={"compress_level": 1})
    plt.close(fig)
    return out_png
