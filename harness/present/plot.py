"""One SVG per run: where the end effector went, how far off it was, what torques it took.

Panels: the reference and actual end-effector paths projected on the two axes
the reference moves along most (a 3-D plot hides more than it shows on paper);
the EE error over run time with disturbance onsets marked; the applied joint
torques (state ``effort``) over run time. Everything comes from the log. Drawn
with harness.present.svg: a browser shows it, and a suite pays milliseconds per
run for it instead of matplotlib's fraction of a second.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harness.contract import vocabulary as vocab
from harness.evaluate.metrics import ee_errors
from harness.log.reader import RunLog
from harness.present import svg

_AXES = "xyz"
WIDTH, HEIGHT = 1300, 850
# panel boxes in figure pixels: the path on the left, error over torques on the right sharing run time
_PATH_BOX = (80, 60, 440, 720)
_ERR_BOX = (640, 60, 640, 320)
_TAU_BOX = (640, 440, 640, 340)
_GREY, _RED, _PURPLE, _BLUE, _GREEN = "#595959", svg.COLOURS[3], svg.COLOURS[4], svg.COLOURS[0], svg.COLOURS[2]


def _title(log: RunLog) -> str:
    run = log.metadata.get("run", {})
    bits = [run.get("scenario") or log.path.parent.name or log.path.stem]
    for key in ("robot", "plant", "clock", "seed"):
        if key in run:
            bits.append(f"{key} {run[key]}")
    return ", ".join(bits)


def _path_panel(ref: np.ndarray, actual: np.ndarray) -> list[str]:
    left, top, w, h = _PATH_BOX
    if not len(ref):
        p = svg.Panel(left, top, w, h, (0.0, 1.0), (0.0, 1.0))
        return [svg.frame(p, "end-effector path", cls="path"), svg.note(p, "no states paired with references")]
    spread = np.ptp(np.vstack([ref, actual]), axis=0)
    a, b = sorted(np.argsort(spread)[-2:])
    xlim, ylim = svg.equal_aspect(svg.data_range(ref[:, a], actual[:, a]), svg.data_range(ref[:, b], actual[:, b]),
                                  w, h)
    p = svg.Panel(left, top, w, h, xlim, ylim)
    return [svg.frame(p, "end-effector path", f"{_AXES[a]} (m)", f"{_AXES[b]} (m)", cls="path"),
            svg.line(p, ref[:, a], ref[:, b], _GREY, 1.5, "6,3", cls="reference"),
            svg.line(p, actual[:, a], actual[:, b], _BLUE, 1.2, cls="actual"),
            svg.marker(p, actual[0, a], actual[0, b], _GREEN),
            svg.legend(p, [svg.Entry("reference", _GREY, "6,3"), svg.Entry("actual", _BLUE),
                           svg.Entry("start", _GREEN, dot=True)], avoid=[(ref[:, a], ref[:, b])])]


def plot_run(log: RunLog, robot, out_svg: str | Path) -> Path:
    out_svg = Path(out_svg)
    si, ri, actual, err = ee_errors(log, robot)
    st = log.states
    t0 = int(st.stamp_ns.min()) if len(st) else 0
    t_state = (st.stamp_ns - t0) / 1e9
    t_pair = (st.stamp_ns[si] - t0) / 1e9 if len(si) else np.zeros(0)
    onsets = [(e.stamp_ns - t0) / 1e9 for _, _, e in log.events if e.kind == vocab.DISTURBANCE_ONSET]
    errors = [(e.stamp_ns - t0) / 1e9 for _, _, e in log.events if e.severity == vocab.ERROR]
    tlim = svg.data_range(t_state, pad=0.03)
    columns = int(_ERR_BOX[2])

    ref = log.references.ee[ri] if len(ri) else np.zeros((0, 3))
    parts = _path_panel(ref, actual)

    # -- EE error over run time
    err_mm = err * 1e3
    pe = svg.Panel(*_ERR_BOX, tlim, svg.data_range(err_mm, floor=0.0))
    parts.append(svg.frame(pe, "end-effector error", "", "EE error (mm)", xticklabels=False, cls="error"))
    entries = []
    parts.append(svg.line(pe, *svg.decimate(t_pair, err_mm, columns), _RED, 1.0, cls="ee-error"))
    if err.size:
        rmse = float(np.sqrt(np.mean(err**2)))
        parts.append(svg.hline(pe, rmse * 1e3, _RED, 1.0, "2,2", cls="rmse"))
        entries.append(svg.Entry(f"RMSE {rmse * 1e3:.2f} mm", _RED, "2,2"))
    for t in onsets:
        parts.append(svg.vline(pe, t, _PURPLE, 1.0, "5,3", cls="onset"))
    if onsets:
        entries.append(svg.Entry("disturbance onset", _PURPLE, "5,3"))
    for t in errors:
        parts.append(svg.vline(pe, t, "black", 1.5, cls="error-event"))
    if errors:
        entries.append(svg.Entry("error event", "black"))
    parts.append(svg.legend(pe, entries, avoid=[(t_pair, err_mm)]))

    # -- applied torques
    effort = st.effort if st.effort.ndim == 2 else np.zeros((len(st), 0))
    names = st.names or tuple(f"joint {j + 1}" for j in range(effort.shape[1]))
    pt = svg.Panel(*_TAU_BOX, tlim, svg.data_range(effort))
    parts.append(svg.frame(pt, "applied joint torques", "run time (s)", "torque (Nm)", cls="torque"))
    for t in onsets:
        parts.append(svg.vline(pt, t, _PURPLE, 1.0, "5,3", cls="onset"))
    tau_entries = []
    for j in range(effort.shape[1]):
        colour = svg.COLOURS[j % len(svg.COLOURS)]
        parts.append(svg.line(pt, *svg.decimate(t_state, effort[:, j], columns), colour, 1.0, cls=f"torque j{j}"))
        tau_entries.append(svg.Entry(names[j] if j < len(names) else f"joint {j + 1}", colour))
    parts.append(svg.legend(pt, tau_entries, columns=min(4, max(1, len(tau_entries))), size=11,
                            avoid=[(t_state, effort[:, j]) for j in range(effort.shape[1])]))

    out_svg.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_svg.with_name(out_svg.name + ".part")
    tmp.write_text(svg.figure(WIDTH, HEIGHT, _title(log), parts))
    tmp.replace(out_svg)
    return out_svg
