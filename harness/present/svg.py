"""Line charts as SVG text: panels with ticks, grid, labels, lines and a legend, nothing else.

The run plot is drawn once per run, so in a suite it is paid per scenario: matplotlib took 0.2-0.5 s of
CPU for it (a fifth of a nightly's worker CPU), this takes milliseconds and the browser draws it. Plain
functions over a ``Panel`` (its box in the figure and its data ranges); every function returns SVG text.
Long series are reduced to what a pixel column can show (``decimate``) before they are written.
"""

from __future__ import annotations

import html
import math
from dataclasses import dataclass

import numpy as np

# matplotlib's default cycle, so the colours read as they did in the PNG plots
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22",
           "#17becf")
FONT = 'font-family="DejaVu Sans, Arial, sans-serif"'
_CHAR_EM = 0.6  # mean advance of a character in ems, for sizing legend boxes without a font


@dataclass(frozen=True)
class Panel:
    """A plotting area: its box in figure pixels (left, top, width, height) and the data range it shows."""

    left: float
    top: float
    width: float
    height: float
    xlim: tuple[float, float]
    ylim: tuple[float, float]

    def px(self, x: np.ndarray | float) -> np.ndarray:
        lo, hi = self.xlim
        return self.left + (np.asarray(x, dtype=float) - lo) * (self.width / (hi - lo))

    def py(self, y: np.ndarray | float) -> np.ndarray:
        lo, hi = self.ylim
        return self.top + self.height - (np.asarray(y, dtype=float) - lo) * (self.height / (hi - lo))


def data_range(*arrays: np.ndarray, pad: float = 0.05, floor: float | None = None) -> tuple[float, float]:
    """The finite span of ``arrays`` widened by ``pad`` of itself on each side (a flat or empty series gets
    a unit-wide span); ``floor`` fixes the lower end."""
    vals = [np.asarray(a, dtype=float).ravel() for a in arrays]
    vals = [v[np.isfinite(v)] for v in vals]
    vals = [v for v in vals if v.size]
    lo, hi = (min(float(v.min()) for v in vals), max(float(v.max()) for v in vals)) if vals else (0.0, 1.0)
    if floor is not None:
        lo = floor
    span = hi - lo
    if span <= 0:
        span = abs(hi) or 1.0
        lo, hi = (lo, lo + span) if floor is not None else (lo - span / 2, hi + span / 2)
    return (lo if floor is not None else lo - pad * span), hi + pad * span


def equal_aspect(xlim: tuple[float, float], ylim: tuple[float, float], width: float,
                 height: float) -> tuple[tuple[float, float], tuple[float, float]]:
    """Widen one of the ranges so that a metre is as long across as up (a circle stays a circle)."""
    sx, sy = (xlim[1] - xlim[0]) / width, (ylim[1] - ylim[0]) / height
    if sx > sy:
        mid, half = (ylim[0] + ylim[1]) / 2, sx * height / 2
        return xlim, (mid - half, mid + half)
    mid, half = (xlim[0] + xlim[1]) / 2, sy * width / 2
    return (mid - half, mid + half), ylim


def nice_ticks(lo: float, hi: float, target: int = 6) -> np.ndarray:
    """Round tick values (1, 2, 2.5 or 5 times a power of ten apart) inside [lo, hi], about ``target`` of them."""
    raw = (hi - lo) / max(1, target)
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step - 1e-9)
    ticks = (first + np.arange(int(math.floor(hi / step + 1e-9)) - first + 1)) * step
    return np.where(np.abs(ticks) < step * 1e-9, 0.0, ticks)


def tick_label(v: float, step: float) -> str:
    """``v`` with as many decimals as the tick step needs (2.5 needs one, 0.05 two), a real minus sign."""
    digits = next((d for d in range(12) if abs(round(step, d) - step) <= 1e-9 * abs(step)), 12) if step > 0 else 0
    return f"{v:.{digits}f}".replace("-", "\u2212")


def decimate(x: np.ndarray, y: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray]:
    """At most 4 points per pixel column: each column's first, lowest, highest and last point, in order, so
    the drawn line looks as with every point, peaks included. Short series pass unchanged."""
    n = len(x)
    if n <= 4 * columns:
        return x, y
    b = -(-n // columns)  # samples per column
    keep = np.zeros(n, dtype=bool)
    starts = np.arange(0, n, b)
    keep[starts] = True
    keep[np.minimum(starts + b, n) - 1] = True
    yy = np.asarray(y, dtype=float)
    fin = np.isfinite(yy)
    lo, hi = np.where(fin, yy, np.inf), np.where(fin, yy, -np.inf)  # a gap never counts as a peak
    full = (n // b) * b
    for a, c in ((0, full), (full, n)):
        if c > a:
            rows = (c - a) // b if c - a >= b else 1
            off = a + np.arange(rows) * b
            keep[off + lo[a:c].reshape(rows, -1).argmin(axis=1)] = True
            keep[off + hi[a:c].reshape(rows, -1).argmax(axis=1)] = True
    return x[keep], y[keep]


def points(panel: Panel, x: np.ndarray, y: np.ndarray) -> str:
    """``x,y`` pairs in pixels, one decimal; non-finite samples left out, and a point within half a pixel
    of the one before it too (a long path, which ``decimate`` cannot cut by columns, stays small)."""
    px, py = panel.px(x), panel.py(y)
    ok = np.isfinite(px) & np.isfinite(py)
    px, py = px[ok], py[ok]
    if len(px) > 1:
        cell = np.round(px * 2.0) + 1j * np.round(py * 2.0)
        moved = np.empty(len(px), dtype=bool)
        moved[0] = True
        np.not_equal(cell[1:], cell[:-1], out=moved[1:])
        moved[-1] = True  # the line ends where the data does
        px, py = px[moved], py[moved]
    return " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(px.tolist(), py.tolist()))


def line(panel: Panel, x: np.ndarray, y: np.ndarray, colour: str, width: float = 1.2, dash: str = "",
         cls: str = "") -> str:
    d = f' stroke-dasharray="{dash}"' if dash else ""
    c = f' class="{cls}"' if cls else ""
    return (f'<polyline{c} points="{points(panel, x, y)}" fill="none" stroke="{colour}" stroke-width="{width}"'
            f'{d} stroke-linejoin="round" clip-path="url(#{_clip_id(panel)})"/>')


def marker(panel: Panel, x: float, y: float, colour: str, r: float = 4.5) -> str:
    return f'<circle cx="{float(panel.px(x)):.1f}" cy="{float(panel.py(y)):.1f}" r="{r}" fill="{colour}"/>'


def _segment(x1: float, x2: float, y1: float, y2: float, colour: str, width: float, dash: str, cls: str) -> str:
    d = f' stroke-dasharray="{dash}"' if dash else ""
    c = f' class="{cls}"' if cls else ""
    return (f'<line{c} x1="{x1:.1f}" x2="{x2:.1f}" y1="{y1:.1f}" y2="{y2:.1f}" stroke="{colour}" '
            f'stroke-width="{width}"{d}/>')


def vline(panel: Panel, x: float, colour: str, width: float = 1.0, dash: str = "", cls: str = "") -> str:
    px = float(panel.px(x))
    return _segment(px, px, panel.top, panel.top + panel.height, colour, width, dash, cls)


def hline(panel: Panel, y: float, colour: str, width: float = 1.0, dash: str = "", cls: str = "") -> str:
    py = float(panel.py(y))
    return _segment(panel.left, panel.left + panel.width, py, py, colour, width, dash, cls)


def _clip_id(panel: Panel) -> str:
    return f"clip{int(panel.left)}x{int(panel.top)}"


def frame(panel: Panel, title: str, xlabel: str = "", ylabel: str = "", xticklabels: bool = True,
          cls: str = "") -> str:
    """The panel's box, grid, ticks with labels, axis labels and title (drawn under the data)."""
    l, t, w, h = panel.left, panel.top, panel.width, panel.height
    out = [f'<g class="panel {cls}" data-title="{html.escape(title)}">',
           f'<clipPath id="{_clip_id(panel)}"><rect x="{l}" y="{t}" width="{w}" height="{h}"/></clipPath>',
           f'<rect x="{l}" y="{t}" width="{w}" height="{h}" fill="white" stroke="black" stroke-width="0.8"/>']
    for axis, (lo, hi) in (("x", panel.xlim), ("y", panel.ylim)):
        ticks = nice_ticks(lo, hi, max(3, int(w // 80)) if axis == "x" else max(3, min(10, int(h // 40))))
        step = float(ticks[1] - ticks[0]) if len(ticks) > 1 else 1.0
        for v in ticks:
            label = html.escape(tick_label(float(v), step))
            if axis == "x":
                p = float(panel.px(v))
                out.append(f'<line x1="{p:.1f}" x2="{p:.1f}" y1="{t}" y2="{t + h}" stroke="#000" stroke-opacity="0.12"/>'
                           f'<line x1="{p:.1f}" x2="{p:.1f}" y1="{t + h}" y2="{t + h + 4}" stroke="black"/>')
                if xticklabels:
                    out.append(f'<text class="xtick" x="{p:.1f}" y="{t + h + 17}" text-anchor="middle" font-size="12" '
                               f'{FONT}>{label}</text>')
            else:
                p = float(panel.py(v))
                out.append(f'<line x1="{l}" x2="{l + w}" y1="{p:.1f}" y2="{p:.1f}" stroke="#000" stroke-opacity="0.12"/>'
                           f'<line x1="{l - 4}" x2="{l}" y1="{p:.1f}" y2="{p:.1f}" stroke="black"/>'
                           f'<text class="ytick" x="{l - 7}" y="{p + 4:.1f}" text-anchor="end" font-size="12" '
                           f'{FONT}>{label}</text>')
    out.append(f'<text x="{l + w / 2:.1f}" y="{t - 8}" text-anchor="middle" font-size="15" {FONT}>'
               f"{html.escape(title)}</text>")
    if xlabel:
        out.append(f'<text x="{l + w / 2:.1f}" y="{t + h + 36}" text-anchor="middle" font-size="13" {FONT}>'
                   f"{html.escape(xlabel)}</text>")
    if ylabel:
        out.append(f'<text x="{l - 52}" y="{t + h / 2:.1f}" text-anchor="middle" font-size="13" {FONT} '
                   f'transform="rotate(-90 {l - 52} {t + h / 2:.1f})">{html.escape(ylabel)}</text>')
    out.append("</g>")
    return "".join(out)


@dataclass(frozen=True)
class Entry:
    """One legend row: its label and how its line looks (``dot``: a marker instead of a line)."""

    label: str
    colour: str
    dash: str = ""
    dot: bool = False


def legend(panel: Panel, entries: list[Entry], avoid: tuple | list[tuple[np.ndarray, np.ndarray]] = (),
           columns: int = 1, size: int = 12) -> str:
    """A boxed legend in the corner of ``panel`` that covers the fewest of the ``avoid`` points (data units)."""
    if not entries:
        return ""
    rows = math.ceil(len(entries) / columns)
    col_w = 34 + max(len(e.label) for e in entries) * size * _CHAR_EM
    w, h = columns * col_w + 8, rows * (size + 7) + 8
    corners = [(panel.left + panel.width - w - 6, panel.top + 6), (panel.left + 6, panel.top + 6),
               (panel.left + panel.width - w - 6, panel.top + panel.height - h - 6),
               (panel.left + 6, panel.top + panel.height - h - 6)]
    if avoid:
        px = np.concatenate([panel.px(x) for x, _ in avoid])
        py = np.concatenate([panel.py(y) for _, y in avoid])

        def covered(c: tuple[float, float]) -> int:
            return int(np.count_nonzero((px >= c[0]) & (px <= c[0] + w) & (py >= c[1]) & (py <= c[1] + h)))

        x0, y0 = min(corners, key=covered)  # min keeps the first of equals: upper right by default
    else:
        x0, y0 = corners[0]
    out = [f'<g class="legend"><rect x="{x0:.1f}" y="{y0:.1f}" width="{w:.1f}" height="{h:.1f}" fill="white" '
           f'fill-opacity="0.85" stroke="#ccc" rx="3"/>']
    for i, e in enumerate(entries):
        cx, cy = x0 + 8 + (i // rows) * col_w, y0 + 4 + (i % rows) * (size + 7) + (size + 7) / 2
        if e.dot:
            out.append(f'<circle cx="{cx + 12:.1f}" cy="{cy:.1f}" r="4" fill="{e.colour}"/>')
        else:
            d = f' stroke-dasharray="{e.dash}"' if e.dash else ""
            out.append(f'<line x1="{cx:.1f}" x2="{cx + 24:.1f}" y1="{cy:.1f}" y2="{cy:.1f}" stroke="{e.colour}" '
                       f'stroke-width="1.5"{d}/>')
        out.append(f'<text x="{cx + 30:.1f}" y="{cy + size * 0.36:.1f}" font-size="{size}" {FONT}>'
                   f"{html.escape(e.label)}</text>")
    out.append("</g>")
    return "".join(out)


def note(panel: Panel, text: str) -> str:
    return (f'<text x="{panel.left + panel.width / 2:.1f}" y="{panel.top + panel.height / 2:.1f}" text-anchor="middle" '
            f'font-size="13" {FONT}>{html.escape(text)}</text>')


def figure(width: int, height: int, title: str, parts: list[str]) -> str:
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
            f'viewBox="0 0 {width} {height}" role="img"><title>{html.escape(title)}</title>'
            f'<rect width="{width}" height="{height}" fill="white"/>'
            f'<text x="{width / 2}" y="26" text-anchor="middle" font-size="16" {FONT}>{html.escape(title)}</text>'
            + "".join(parts) + "</svg>\n")
