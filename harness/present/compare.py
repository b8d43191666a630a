"""``hil compare``'s screen and figure: two runs side by side, and an arm's log replayed through the sim.

The tables fit one terminal screen (a row per joint, a row per check that is not skipped on both). The
SVGs are drawn with harness.present.svg: both end-effector paths and the reference on the plane the
reference moves in most, and the difference over run time (EE and per-joint q); for a replay, the median
and 95th percentile joint error against the time since the start state, one line per joint and model.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from harness.evaluate.compare import Comparison, Replay
from harness.present import svg

_AXES = "xyz"
_GREY, _BLUE, _ORANGE, _GREEN = "#595959", svg.COLOURS[0], svg.COLOURS[1], svg.COLOURS[2]


def _num(x: float, digits: int = 4) -> str:
    return f"{x:.{digits}g}" if math.isfinite(x) else "n/a"


# ------------------------------------------------------------------ two runs


def format_comparison(c: Comparison, svg_path: Path | None = None) -> str:
    a, b = c.a, c.b
    names = a.robot.joint_names
    lines = [f"compare {a.scenario.name}: {len(c.seq)} states aligned by seq (A only {c.only_a}, B only {c.only_b})",
             f"  A  {a.label}  {a.log.path}", f"  B  {b.label}  {b.log.path}",
             f"  {'B - A':10}" + "".join(f"{f'{d.name} rms':>11}{f'{d.name} max':>11}{'at s':>7}" for d in c.diffs.values())]
    for j, name in enumerate(names):
        row = f"  {name[:10]:10}"
        for d in c.diffs.values():
            row += f"{_num(d.rms[j]):>11}{_num(d.max[j]):>11}{d.at_s[j]:>7.2f}"
        lines.append(row)
    lines.append("  units: " + ", ".join(f"{d.name} {d.unit}" for d in c.diffs.values()))
    ee = c.ee_diff
    if ee.size:
        k = int(np.argmax(ee))
        lines.append(f"  end effector |B - A|: rms {np.sqrt(np.mean(ee**2)) * 1e3:.3f} mm, max {ee[k] * 1e3:.3f} mm "
                     f"at t={c.t_s[k]:.2f} s (state {c.seq[k]})")
    lines.append(f"  {'verdict':20}{'A':>12}{'B':>12}")
    for v in c.verdicts:
        if v.a == v.b == "SKIP":
            continue
        lines.append(f"  {v.name[:20]:20}{v.a:>12}{v.b:>12}" + ("" if v.agree else "   <- differs"))
    skipped = sum(v.a == v.b == "SKIP" for v in c.verdicts)
    if skipped:
        lines.append(f"  ({skipped} skipped on both)")
    off = c.disagreements
    head = "SAME" if not off else "DIFFER"
    lines.append(f"{head}  {len(c.verdicts) - len(off)} of {len(c.verdicts)} verdicts agree"
                 + (f"; differ: {', '.join(f'{v.name} ({v.a} vs {v.b})' for v in off)}" if off else ""))
    if svg_path is not None:
        lines.append(f"  figure: {svg_path}")
    return "\n".join(lines)


WIDTH, HEIGHT = 1300, 850
_PATH_BOX = (80, 60, 440, 720)
_EE_BOX = (640, 60, 640, 320)
_Q_BOX = (640, 440, 640, 340)


def plot_comparison(c: Comparison, out_svg: str | Path) -> Path:
    ref = c.ee_ref[np.all(np.isfinite(c.ee_ref), axis=1)]
    both = np.vstack([c.ee_a, c.ee_b, ref])
    parts: list[str] = []
    left, top, w, h = _PATH_BOX
    if len(both):
        spread = np.ptp(ref if len(ref) > 1 else both, axis=0)
        ia, ib = sorted(np.argsort(spread)[-2:])
        xlim, ylim = svg.equal_aspect(svg.data_range(both[:, ia]), svg.data_range(both[:, ib]), w, h)
        p = svg.Panel(left, top, w, h, xlim, ylim)
        parts += [svg.frame(p, "end-effector paths", f"{_AXES[ia]} (m)", f"{_AXES[ib]} (m)", cls="path"),
                  svg.line(p, ref[:, ia], ref[:, ib], _GREY, 1.5, "6,3", cls="reference"),
                  svg.line(p, c.ee_a[:, ia], c.ee_a[:, ib], _BLUE, 1.2, cls="a"),
                  svg.line(p, c.ee_b[:, ia], c.ee_b[:, ib], _ORANGE, 1.2, "4,2", cls="b"),
                  svg.marker(p, c.ee_a[0, ia], c.ee_a[0, ib], _GREEN),
                  svg.legend(p, [svg.Entry("reference (A)", _GREY, "6,3"), svg.Entry("A", _BLUE),
                                 svg.Entry("B", _ORANGE, "4,2"), svg.Entry("start", _GREEN, dot=True)],
                             avoid=[(ref[:, ia], ref[:, ib])])]
    else:
        p = svg.Panel(left, top, w, h, (0.0, 1.0), (0.0, 1.0))
        parts += [svg.frame(p, "end-effector paths", cls="path"), svg.note(p, "no aligned states")]

    tlim = svg.data_range(c.t_s, pad=0.03)
    columns = int(_EE_BOX[2])
    ee_mm = c.ee_diff * 1e3
    pe = svg.Panel(*_EE_BOX, tlim, svg.data_range(ee_mm, floor=0.0))
    parts += [svg.frame(pe, "end-effector difference |B - A|", "", "EE difference (mm)", xticklabels=False,
                        cls="ee-difference"),
              svg.line(pe, *svg.decimate(c.t_s, ee_mm, columns), svg.COLOURS[3], 1.0, cls="ee-diff")]

    dq = c.diffs["q"]
    qd = c.q_diff
    pq = svg.Panel(*_Q_BOX, tlim, svg.data_range(qd))
    parts.append(svg.frame(pq, "joint position difference B - A", "run time (s)", "q difference (rad)", cls="q-difference"))
    entries = []
    for j, name in enumerate(c.a.robot.joint_names):
        colour = svg.COLOURS[j % len(svg.COLOURS)]
        parts.append(svg.line(pq, *svg.decimate(c.t_s, qd[:, j], columns), colour, 1.0, cls=f"q-diff j{j}"))
        entries.append(svg.Entry(f"{name} (max {dq.max[j]:.3g})", colour))
    parts.append(svg.legend(pq, entries, columns=min(3, max(1, len(entries))), size=11,
                            avoid=[(c.t_s, qd[:, j]) for j in range(qd.shape[1])]))
    title = f"compare {c.a.scenario.name}: A {c.a.label} vs B {c.b.label}"
    return _write(out_svg, svg.figure(WIDTH, HEIGHT, title, parts))


def _write(out_svg: str | Path, text: str) -> Path:
    out_svg = Path(out_svg)
    out_svg.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_svg.with_name(out_svg.name + ".part")
    tmp.write_text(text)
    tmp.replace(out_svg)
    return out_svg


# ------------------------------------------------------------------ replay


def format_replay(log_path: Path, replays: list[tuple[str, Replay]], svg_path: Path | None = None) -> str:
    """A table per model: per joint the median and p95 |q_sim - q_log| (mrad) at each horizon."""
    first = replays[0][1]
    lines = [f"replay {log_path}: {first.source} torques open loop through MuJoCo from {first.starts} logged states "
             f"({first.dt_s * 1e3:g} ms rows); joint error |q_sim - q_log| in mrad, median / p95"]
    for label, r in replays:
        lines.append(f"  {label}")
        lines.append(f"    {'joint':12}" + "".join(f"{f'{h:g} s (n={n})':>22}" for h, n in zip(r.horizons_s, r.counts)))
        for j, name in enumerate(r.robot.joint_names):
            lines.append(f"    {name[:12]:12}" + "".join(f"{_num(r.median[k, j] * 1e3, 3):>12} / {_num(r.p95[k, j] * 1e3, 3):>7}"
                                                       for k in range(len(r.horizons_s))))
        worst = [np.nanmax(r.median[k]) if np.any(np.isfinite(r.median[k])) else math.nan
                 for k in range(len(r.horizons_s))]
        lines.append(f"    {'worst joint':12}" + "".join(f"{_num(x * 1e3, 3):>12}{'':10}" for x in worst))
    if svg_path is not None:
        lines.append(f"  figure: {svg_path}")
    return "\n".join(lines)


_MED_BOX = (90, 60, 1150, 330)
_P95_BOX = (90, 460, 1150, 330)


def plot_replay(log_path: Path, replays: list[tuple[str, Replay]], out_svg: str | Path) -> Path:
    parts: list[str] = []
    curves = [(label, r) for label, r in replays if r.curve_t.size]
    t = curves[0][1].curve_t if curves else np.zeros(0)
    tlim = svg.data_range(np.concatenate([[0.0], t]), pad=0.02)
    dashes = ("", "6,3", "2,2", "8,2,2,2")
    for box, what, attr in ((_MED_BOX, "median", "curve_median"), (_P95_BOX, "95th percentile", "curve_p95")):
        ys = [getattr(r, attr) * 1e3 for _l, r in curves]
        p = svg.Panel(*box, tlim, svg.data_range(*ys, floor=0.0))
        parts.append(svg.frame(p, f"open-loop joint error, {what} over start states", "time since the start state (s)",
                               "|q_sim - q_log| (mrad)", cls=f"replay-{attr}"))
        entries = []
        for m, (label, r) in enumerate(curves):
            y = getattr(r, attr) * 1e3
            for j, name in enumerate(r.robot.joint_names):
                colour = svg.COLOURS[j % len(svg.COLOURS)]
                parts.append(svg.line(p, *svg.decimate(r.curve_t, y[:, j], int(box[2])), colour, 1.2,
                                      dashes[m % len(dashes)], cls=f"model{m} j{j}"))
                if m == 0:
                    entries.append(svg.Entry(name, colour))
            entries.append(svg.Entry(label, "black", dashes[m % len(dashes)]))
        for h in (curves[0][1].horizons_s if curves else ()):
            parts.append(svg.vline(p, h, _GREY, 0.8, "3,3", cls="horizon"))
        parts.append(svg.legend(p, entries, columns=2, size=11))
    return _write(out_svg, svg.figure(1300, 850, f"replay of {log_path} through the sim", parts))
