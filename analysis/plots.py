"""Every figure of gearrattle, on sampled arrays and plain records.

SI in (s, m, m/s, m^2/Hz, N*m), display units on the axes (µm, mm/s, ms).  Figures are
:class:`matplotlib.figure.Figure` objects on the Agg canvas: no display, no pyplot state; every
``plot_*`` function writes its file through :func:`save_figure` and returns the figure.

Single runs
    :func:`plot_result` (a Result's signals, one panel each, the meshes' flanks at ±b),
    :func:`plot_time_history` (s(t) with the flanks at ±b), :func:`plot_psd`,
    :func:`plot_impact_histogram`, :func:`plot_time_history_comparison` (several traces of one mesh).
Several meshes of one case
    :func:`plot_mesh_histories`, :func:`plot_mesh_psds`, :func:`plot_impact_speed_histograms`.
A grid of cases ``(lubrication, H_1, H_2)``
    :func:`plot_gi_vs_h1` (the seed paper's Fig. 6), :func:`plot_heatmaps`.
The engine excitation
    :func:`plot_engine_torque` (arrays), :func:`plot_harmonics` (samples an ``EngineCycle``).
Linear analysis
    :func:`plot_campbell` (natural frequencies against engine speed, the engine orders, crossings),
    :func:`plot_frf` (each mesh's response to the engine torque, the modes marked).
Energy
    :func:`plot_energy_budget` (input work, parametric work, each loss, the stored change).
Run-up (``RunupRows`` of gearrattle.analysis.runup)
    :func:`plot_waterfall` (speed x frequency, the orders drawn), :func:`plot_order_cuts`,
    :func:`plot_rattle_vs_speed` (G.I. and impact rate against speed).
The driveline
    :func:`plot_schematic` (the component graph as a torsional schematic, gearrattle.analysis.schematic).

matplotlib is imported on first use, so importing this module costs nothing.
"""
from __future__ import annotations

import itertools
import os
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..components.errors import UserError

__all__ = [
    "DPI", "TRACE_SIZE", "SINGLE_SIZE", "PANEL_WIDTH", "PANEL_HEIGHT", "FRAME_HEIGHT", "FLANK_COLOUR", "MARK_COLOUR", "SERIES_STYLE", "new_figure", "save_figure",
    "plot_time_history", "plot_psd", "plot_impact_histogram", "plot_time_history_comparison",
    "plot_mesh_histories", "plot_mesh_psds", "plot_impact_speed_histograms",
    "plot_gi_vs_h1", "plot_heatmaps", "plot_engine_torque", "plot_harmonics", "plot_result", "default_signals",
    "backlash_of", "check_figure_path", "plot_campbell", "plot_frf",
    "plot_energy_budget", "plot_waterfall", "plot_order_cuts", "plot_rattle_vs_speed", "plot_schematic",
]

# --------------------------------------------------------------------------------------------
# Style, written once
# --------------------------------------------------------------------------------------------
#: resolution of every saved figure, dots per inch
DPI = 100
#: figure sizes, inches: one trace over time; one spectrum or histogram; the width of a column of
#: per-mesh panels and the height each panel adds; the room for titles above and labels below
TRACE_SIZE = (9.0, 3.6)
SINGLE_SIZE = (8.0, 4.0)
PANEL_WIDTH = 10.0
PANEL_HEIGHT = 2.8
FRAME_HEIGHT = 0.6
#: the flank a tooth hits: drive (s = -b) and coast (s = +b)
FLANK_COLOUR = {"drive": "C3", "coast": "C2"}
#: marker lines (excitation frequencies)
MARK_COLOUR = "C3"
#: (lubrication, pair index) -> (marker, colour, legend): the seed paper's Fig. 6 series
SERIES_STYLE = {
    ("starved", 0): ("D", "C0", "1st pair, starved"),
    ("starved", 1): ("s", "C1", "2nd pair, starved"),
    ("full", 0): ("^", "C2", "1st pair, full"),
    ("full", 1): ("x", "C3", "2nd pair, full"),
}
GRID_ALPHA = 0.3
LEGEND_FONT = 7
#: height kept free at the bottom of a figure for a legend below the panels, inches
LEGEND_ROOM_IN = 0.35
LETTERS = "abcdefghijklmnop"
UM = 1e6   # m -> µm
MM = 1e3   # m -> mm, s -> ms


def new_figure(figsize: tuple[float, float]):
    """A Figure on its own Agg canvas (no pyplot: nothing global to close)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path, *, dpi: float = DPI, legend_below: bool = False, tight: bool = True):
    """Lay out and write ``fig`` to ``path`` (format from the suffix, PNG without one), through a
    temporary file beside it so that an interrupted save leaves no half-written figure.
    ``legend_below``: keep the strip of :func:`legend_below` free; ``tight``: False keeps the axes
    where the figure put them."""
    path = Path(path)
    fmt = path.suffix[1:].lower() or "png"
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    bottom = LEGEND_ROOM_IN / fig.get_figheight() if legend_below else 0.0
    if tight:
        fig.tight_layout(rect=(0.0, bottom, 1.0, 1.0))
    try:
        fig.savefig(tmp, dpi=dpi, format=fmt)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return fig


def legend_right(ax, **kwargs):
    """The axes' legend beside its right edge, off the data (the layout makes room for it)."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=LEGEND_FONT,
                     **kwargs)


def legend_below(fig, handles, labels):
    """One legend for the whole figure in a strip below the panels (save with ``legend_below=True``)."""
    return fig.legend(handles, labels, loc="lower center", ncol=max(1, len(labels)), fontsize=LEGEND_FONT,
                      frameon=False, bbox_to_anchor=(0.5, 0.0))


def _arr(x) -> np.ndarray:
    return np.asarray(x if x is not None else [], dtype=float).ravel()


def _flank_lines(ax, b: float) -> None:
    """The flanks of a backlash gap at s = -b (drive) and +b (coast), in µm."""
    ax.axhline(-b * UM, color=FLANK_COLOUR["drive"], ls="--", lw=0.9, label="drive flanks (s = -b)")
    ax.axhline(+b * UM, color=FLANK_COLOUR["coast"], ls="--", lw=0.9, label="coast flanks (s = +b)")


def _marks(ax, mark, y: float = 0.97) -> None:
    for fm in mark or ():
        ax.axvline(fm, color=MARK_COLOUR, ls=":", lw=1.0)
        ax.text(fm, y, f" {fm:g} Hz", color=MARK_COLOUR, fontsize=8, va="top", transform=ax.get_xaxis_transform())


def _speed_histogram(ax, drive, coast, bins: int, labels: tuple[str, str]) -> int:
    """Approach speeds (m/s, shown in mm/s) of the drive and coast flanks on common bin edges;
    returns the number of impacts drawn."""
    vd, vc = _arr(drive) * MM, _arr(coast) * MM
    both = np.concatenate([vd, vc])
    edges = np.histogram_bin_edges(both if both.size else np.array([0.0, 1.0]), bins=bins)
    ax.hist(vd, bins=edges, alpha=0.6, color=FLANK_COLOUR["drive"], label=labels[0])
    ax.hist(vc, bins=edges, alpha=0.6, color=FLANK_COLOUR["coast"], label=labels[1])
    return int(both.size)


# --------------------------------------------------------------------------------------------
# Single runs
# --------------------------------------------------------------------------------------------
def plot_time_history(t, s, b: float, path, title: str = ""):
    """s(t) (m, shown in µm) with the flanks at -b (drive) and +b (coast)."""
    t, s = _arr(t), _arr(s)
    fig = new_figure(TRACE_SIZE)
    ax = fig.subplots()
    ax.plot(t, s * UM, lw=0.7, color="C0")
    _flank_lines(ax, b)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("s [µm]")
    ax.set_xlim(t[0], t[-1])
    ax.grid(True, alpha=GRID_ALPHA)
    legend_right(ax)
    ax.set_title(title)
    return save_figure(fig, path)


def plot_psd(f, P, path, title: str = "", mark=(25.0, 50.0), *, fmax: float | None = 500.0, unit: str = "m"):
    """A semilog PSD (``unit``²/Hz, ``unit`` that of the signal) with dotted markers at the frequencies
    in ``mark`` (Hz)."""
    f, P = _arr(f), _arr(P)
    fig = new_figure(SINGLE_SIZE)
    ax = fig.subplots()
    pos = P > 0.0
    ax.semilogy(f[pos], P[pos], lw=0.8, color="C0")
    _marks(ax, mark, y=1.0)
    ax.set_xlim(0.0, fmax if fmax is not None else f[-1])
    ax.set_xlabel("frequency [Hz]")
    ax.set_ylabel(f"PSD [{unit}²/Hz]")
    ax.grid(True, which="both", alpha=GRID_ALPHA)
    ax.set_title(title)
    return save_figure(fig, path)


def plot_impact_histogram(stats, path, title: str = "", *, bins: int = 30):
    """Approach speeds on the drive and coast flanks of an ``ImpactStats`` (m/s, shown in mm/s)."""
    fig = new_figure(SINGLE_SIZE)
    ax = fig.subplots()
    d, c = stats.drive, stats.coast
    _speed_histogram(ax, d.velocities, c.velocities, bins,
                     (f"drive: {d.count} impacts, {d.rate:.0f}/s", f"coast: {c.count} impacts, {c.rate:.0f}/s"))
    ax.set_xlabel("approach speed [mm/s]")
    ax.set_ylabel("impacts [-]")
    ax.grid(True, alpha=GRID_ALPHA)
    legend_right(ax)
    ax.set_title(title)
    return save_figure(fig, path)


def plot_time_history_comparison(series: Sequence[tuple], b: float, path, *, mesh: str = "", title: str = ""):
    """Several traces of one mesh's s over time: ``series`` is ``(t, s, label)`` or ``(t, s, label,
    line style)`` per trace (s, m); time shown in ms, s in µm, flanks at ±b."""
    fig = new_figure(TRACE_SIZE)
    ax = fig.subplots()
    for tr in series:
        t, s, label = tr[:3]
        ax.plot(_arr(t) * MM, _arr(s) * UM, tr[3] if len(tr) > 3 else "-", label=label)
    _flank_lines(ax, b)
    ax.set_xlabel("time [ms]")
    ax.set_ylabel(f"{mesh + ' ' if mesh else ''}line-of-action displacement s [µm]")
    ax.grid(True, alpha=GRID_ALPHA)
    legend_right(ax)
    ax.set_title(title)
    return save_figure(fig, path)


# --------------------------------------------------------------------------------------------
# Several meshes of one case
# --------------------------------------------------------------------------------------------
def _mesh_panels(meshes, panel_height: float, panel_titles):
    """A figure with one titled panel per mesh, (a), (b), ... from the top: (fig, [(axes, mesh)])."""
    fig = new_figure((PANEL_WIDTH, panel_height * len(meshes) + FRAME_HEIGHT))
    axes = fig.subplots(len(meshes), 1, squeeze=False)[:, 0]
    for ax, m, letter in zip(axes, meshes, LETTERS):
        ax.set_title(f"({letter}) {(panel_titles or {}).get(m, m)}", fontsize=10)
    return fig, list(zip(axes, meshes))


def plot_mesh_histories(t, s_by_mesh: Mapping[str, object], b_by_mesh: Mapping[str, float], path, *,
                        panel_titles: Mapping[str, str] | None = None, title: str = ""):
    """One panel per mesh (in the order of ``s_by_mesh``): s (m, shown in µm) over ``t`` (s) with the
    flanks at ±b.  A mesh whose s does not match ``t`` gets its flanks only."""
    t = _arr(t)
    fig, panels = _mesh_panels(list(s_by_mesh), PANEL_HEIGHT, panel_titles)
    for ax, m in panels:
        s = _arr(s_by_mesh[m])
        if t.size and s.size == t.size:
            ax.plot(t, s * UM, lw=0.6, color="C0")
            ax.set_xlim(t[0], t[-1])
        _flank_lines(ax, b_by_mesh[m])
        ax.set_ylabel("s = r_S Δθ [µm]")
        ax.grid(True, alpha=GRID_ALPHA)
    legend_right(panels[0][0])
    panels[-1][0].set_xlabel("time [s]")
    fig.suptitle(title)
    return save_figure(fig, path)


def plot_mesh_psds(f, P_by_mesh: Mapping[str, object], path, *, panel_titles: Mapping[str, str] | None = None,
                   title: str = "", mark=(25.0, 50.0), fmax: float = 500.0):
    """One semilog panel per mesh of the PSD of s (m²/Hz, shown in µm²/Hz), markers at ``mark`` Hz."""
    f = _arr(f)
    fig, panels = _mesh_panels(list(P_by_mesh), PANEL_HEIGHT + 0.1, panel_titles)
    for ax, m in panels:
        P = _arr(P_by_mesh[m])
        if f.size and P.size == f.size:
            pos = P > 0
            ax.semilogy(f[pos], P[pos] * UM ** 2, lw=0.8, color="C0")
        _marks(ax, mark)
        ax.set_xlim(0.0, fmax)
        ax.set_ylabel("PSD of s [µm²/Hz]")
        ax.grid(True, which="both", alpha=GRID_ALPHA)
    panels[-1][0].set_xlabel("frequency [Hz]")
    fig.suptitle(title)
    return save_figure(fig, path)


def plot_impact_speed_histograms(columns: Sequence[tuple[str, Mapping]], meshes: Sequence[str], path, *,
                                 bins: int = 30, title: str = ""):
    """Impact-speed distributions: one row per mesh, one column per ``(label, flanks)`` of
    ``columns``, where ``flanks[mesh] = {"drive": (speeds m/s, rate 1/s), "coast": (...)}``."""
    fig = new_figure((3.6 * len(columns) + 0.5, (PANEL_HEIGHT + 0.1) * len(meshes) + FRAME_HEIGHT))
    axes = fig.subplots(len(meshes), len(columns), squeeze=False)
    for j, (label, flanks) in enumerate(columns):
        for i, m in enumerate(meshes):
            ax = axes[i, j]
            (vd, rd), (vc, rc) = flanks[m]["drive"], flanks[m]["coast"]
            if _speed_histogram(ax, vd, vc, bins, ("drive flanks", "coast flanks")):
                ax.set_yscale("log")  # counts fall over decades; an empty panel stays linear
            ax.set_title(f"{m}, {label}\ndrive {rd:.0f}/s, coast {rc:.0f}/s", fontsize=8)
            ax.grid(True, alpha=GRID_ALPHA)
            if i == len(meshes) - 1:
                ax.set_xlabel("impact speed [mm/s]")
            if j == 0:
                ax.set_ylabel("impacts (all runs) [-]")
    legend_below(fig, *axes[0, 0].get_legend_handles_labels())
    fig.suptitle(title)
    return save_figure(fig, path, legend_below=True)


# --------------------------------------------------------------------------------------------
# A grid of cases (lubrication, H_1, H_2)
# --------------------------------------------------------------------------------------------
def _grid_values(table, lubs) -> tuple[list, list]:
    keys = [k for k in table if k[0] in lubs]
    return sorted({k[1] for k in keys}), sorted({k[2] for k in keys})


def plot_gi_vs_h1(gi: Mapping[tuple, Mapping[str, tuple]], meshes: Sequence[str], path, *, n_runs: int,
                  title: str = "Fig. 6 reproduced: gear index vs H_1 (ensemble mean ± s.e.)"):
    """G.I. over H_1 (N·m), one panel per H_2 (at most five), error bars = standard errors; the last
    panel shows which cases of the grid are there.  ``gi[(lub, H_1, H_2)][mesh] = (mean, sem)`` holds
    the finished cases of lubrications "starved" and "full"."""
    h1s, h2s = _grid_values(gi, ("starved", "full"))
    fig = new_figure((13.0, 8.0))
    axes = fig.subplots(2, 3).ravel()
    for i, h2 in enumerate(h2s[:5]):
        ax = axes[i]
        for (lub, mi), (mk, col, label) in SERIES_STYLE.items():
            if mi >= len(meshes):
                continue
            pts = [(h1, *gi[(lub, h1, h2)][meshes[mi]]) for h1 in h1s
                   if (lub, h1, h2) in gi and meshes[mi] in gi[(lub, h1, h2)]]
            if not pts:
                continue
            x, y, e = (np.array(v, dtype=float) for v in zip(*pts))
            ax.errorbar(x, y, yerr=np.where(np.isfinite(e), e, 0.0), marker=mk, color=col, ms=5, lw=1.0,
                        capsize=3, label=label, mfc="none" if mk == "s" else col)
        ax.set_title(f"({LETTERS[i]}) H_2 = {h2:g} N·m")
        ax.set_xlabel("H_1 [N·m]")
        ax.set_ylabel("G.I. [-]")
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=GRID_ALPHA)
    _grid_panel(axes[5], gi, h1s, h2s, n_runs, LETTERS[min(len(h2s), 5)])
    for j in range(len(h2s[:5]), 5):
        axes[j].axis("off")
    handles = {}
    for ax in axes[:5]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    legend_below(fig, list(handles.values()), list(handles))
    fig.suptitle(title)
    return save_figure(fig, path, legend_below=True)


def _grid_panel(ax, gi, h1s, h2s, n_runs: int, letter: str) -> None:
    """The cases of the grid as a table: S / F where the starved / full case is there."""
    ax.axis("off")
    ax.set_title(f"({letter}) prospect of the numerical experimentation", fontsize=10)
    if not (h1s and h2s):
        return
    cell = [["".join(tag if (lub, h1, h2) in gi else "–" for lub, tag in (("starved", "S"), ("full", "F")))
             for h1 in h1s] for h2 in h2s]
    tab = ax.table(cellText=cell, rowLabels=[f"H_2 = {h:g}" for h in h2s],
                   colLabels=[f"H_1 = {h:g}" for h in h1s], loc="center", cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(8)
    tab.scale(1.0, 1.4)
    ax.text(0.5, 0.02, f"S = starved, F = full; {n_runs} perturbed runs per case", ha="center",
            transform=ax.transAxes, fontsize=8)


def plot_heatmaps(table: Mapping[tuple, Mapping[str, tuple]], meshes: Sequence[str], path, *, label: str,
                  log: bool = False, lubs: Sequence[str] = ("starved", "full")):
    """One heat map over (H_1, H_2) per mesh (rows) and lubrication (columns) of
    ``table[(lub, H_1, H_2)][mesh] = (value, sem)`` in the units of ``label``; each cell is
    annotated with value ± sem, ``log`` colours by log10 of the value."""
    lubs = list(lubs)
    h1s, h2s = _grid_values(table, lubs)
    fig = new_figure((4.2 * len(lubs) + 1.0, 3.4 * len(meshes) + FRAME_HEIGHT))
    axes = np.atleast_2d(fig.subplots(len(meshes), len(lubs), squeeze=False))
    for i, m in enumerate(meshes):
        for j, lub in enumerate(lubs):
            vals = np.full((len(h2s), len(h1s)), np.nan)
            sems = np.full_like(vals, np.nan)
            for a, h2 in enumerate(h2s):
                for b_, h1 in enumerate(h1s):
                    cell = table.get((lub, h1, h2), {}).get(m)
                    if cell is not None:
                        vals[a, b_], sems[a, b_] = cell
            _heatmap(fig, axes[i, j], vals, sems, h1s, h2s, f"log10 {label}" if log else label, log)
            axes[i, j].set_title(f"{m}, {lub}", fontsize=10)
    return save_figure(fig, path)


def _heatmap(fig, ax, vals, sems, h1s, h2s, label: str, log: bool) -> None:
    ax.set_xlabel("H_1 [N·m]")
    ax.set_ylabel("H_2 [N·m]")
    if not vals.size:  # no finished case: an empty image would warn and show nothing
        ax.text(0.5, 0.5, "no finished case", ha="center", va="center", transform=ax.transAxes)
        return
    show = np.log10(vals) if log else vals
    im = ax.imshow(show, origin="lower", aspect="auto", cmap="viridis")
    ax.set_xticks(range(len(h1s)), [f"{h:g}" for h in h1s])
    ax.set_yticks(range(len(h2s)), [f"{h:g}" for h in h2s])
    finite = show[np.isfinite(show)]
    mid = float(np.mean([finite.min(), finite.max()])) if finite.size else 0.0
    for a in range(len(h2s)):
        for b_ in range(len(h1s)):
            if np.isfinite(vals[a, b_]):
                txt = f"{vals[a, b_]:.3g}"
                if np.isfinite(sems[a, b_]):
                    txt += f"\n±{sems[a, b_]:.2g}"
                ax.text(b_, a, txt, ha="center", va="center", fontsize=6.5, color="w" if show[a, b_] < mid else "k")
    cb = fig.colorbar(im, ax=ax, shrink=0.85)
    cb.set_label(label, fontsize=8)


# --------------------------------------------------------------------------------------------
# The engine excitation
# --------------------------------------------------------------------------------------------
def plot_engine_torque(angle_deg, cylinder_torques, total, order, amplitude, path, *, n_orders: float,
                       title: str = ""):
    """Two panels: the torque (N·m) of each cylinder (rows of ``cylinder_torques``, cylinders 1..n)
    and their total over the crank angle (deg, one 720 deg cycle), and the order amplitudes (N·m)."""
    deg = _arr(angle_deg)
    cyl = np.atleast_2d(np.asarray(cylinder_torques, dtype=float))
    total = _arr(total)
    fig = new_figure((9.0, 7.0))
    ax1, ax2 = fig.subplots(2, 1)
    for c, tc in enumerate(cyl, start=1):
        ax1.plot(deg, tc, lw=0.8, alpha=0.8, label=f"cyl {c}")
    ax1.plot(deg, total, "k", lw=1.6, label="total")
    ax1.axhline(float(np.mean(total)), color="k", ls=":", lw=0.8, label="mean")
    ax1.set_xlim(0.0, 720.0)
    ax1.set_xticks(np.arange(0, 721, 90))
    ax1.set_xlabel("crank angle from cylinder-1 firing TDC [deg]")
    ax1.set_ylabel("torque [N·m]")
    ax1.grid(True, alpha=GRID_ALPHA)
    legend_right(ax1)
    ax2.bar(_arr(order), _arr(amplitude), width=0.35, color="C0")
    ax2.set_xlabel("order [-] (multiples of crank speed)")
    ax2.set_ylabel("amplitude [N·m]")
    ax2.set_xticks(np.arange(0, n_orders + 1, 2))
    ax2.grid(True, axis="y", alpha=GRID_ALPHA)
    fig.suptitle(title)
    return save_figure(fig, path)


def plot_harmonics(cycle, path, *, n_orders: float = 24, title: str | None = None):
    """:func:`plot_engine_torque` of an engine cycle (``gearrattle.components.crank_engine.EngineCycle``):
    sampled at 2880 crank angles over its 720 deg cycle, orders up to ``n_orders``."""
    th = cycle.cycle_grid(2880)
    spec = cycle.orders(n_orders)
    if title is None:
        title = (f"engine torque at {cycle.speed_rpm:g} rev/min, indicated mean "
                 f"{cycle.indicated_mean_torque():.1f} N·m")
    return plot_engine_torque(np.degrees(th), cycle.cylinder_torques(th), cycle.torque(th), spec.order,
                              spec.amplitude, path, n_orders=n_orders, title=title)



# --------------------------------------------------------------------------------------------
# One run's signals (a Result; gearrattle simulate --plot, gearrattle plot)
# --------------------------------------------------------------------------------------------
# The driveline drawn (gearrattle.analysis.schematic.layout places; this draws)
#: grid pitch in data units (columns, rows) and inches per data unit
SCHEMATIC_PITCH = (1.5, 1.7)
SCHEMATIC_INCH = 0.95
#: half length of an element's glyph along its shaft, data units
_HALF = 0.42
SCHEMATIC_INK = "black"
SCHEMATIC_FILL = "#d9d9d9"


def _zigzag(ax, x0, x1, y, *, amp=0.07, n=6, vertical=False):
    """A spring from x0 to x1 at y (or from y=x0 to y=x1 at x=y when ``vertical``)."""
    u = np.linspace(x0, x1, 2 * n + 3)
    v = np.zeros_like(u)
    v[2:-2:2], v[3:-2:2] = amp, -amp
    v[-2] = 0.0
    xs, ys = (v + y, u) if vertical else (u, v + y)
    ax.plot(xs, ys, color=SCHEMATIC_INK, lw=1.0)


def _dashpot(ax, x0, x1, y, *, w=0.07):
    """A damper from x0 to x1 at y: rod, cylinder, piston."""
    xm = 0.5 * (x0 + x1)
    ax.plot([x0, xm + 0.02], [y, y], color=SCHEMATIC_INK, lw=1.0)
    ax.plot([xm + 0.02, xm + 0.02], [y - 0.75 * w, y + 0.75 * w], color=SCHEMATIC_INK, lw=1.4)
    ax.plot([xm + 0.12, xm - 0.08, xm - 0.08, xm + 0.12], [y + w, y + w, y - w, y - w], color=SCHEMATIC_INK, lw=1.0)
    ax.plot([xm + 0.12, x1], [y, y], color=SCHEMATIC_INK, lw=1.0)


def _ground(ax, x, y, *, vertical_wall=True, size=0.16):
    """The ground: a wall with hatching, at x (a vertical wall) or at y (a floor)."""
    ticks = np.linspace(-size, size, 5)
    if vertical_wall:
        ax.plot([x, x], [y - size, y + size], color=SCHEMATIC_INK, lw=1.6)
        for t in ticks:
            ax.plot([x, x + 0.06], [y + t, y + t - 0.06], color=SCHEMATIC_INK, lw=0.8)
    else:
        ax.plot([x - size, x + size], [y, y], color=SCHEMATIC_INK, lw=1.6)
        for t in ticks:
            ax.plot([x + t, x + t - 0.06], [y, y - 0.06], color=SCHEMATIC_INK, lw=0.8)


def _glyph(ax, symbol: str, cx: float, cy: float, vertical: bool, disc_height: float, text: str) -> None:
    """One component's symbol centred at (cx, cy)."""
    from matplotlib.patches import Circle, FancyArrowPatch, Rectangle
    a, b = cx - _HALF, cx + _HALF
    if symbol == "disc":
        ax.add_patch(Rectangle((cx - 0.07, cy - disc_height / 2), 0.14, disc_height, facecolor=SCHEMATIC_FILL,
                               edgecolor=SCHEMATIC_INK, lw=1.0))
    elif symbol == "spring":
        _zigzag(ax, a, b, cy)
    elif symbol == "damper":
        _dashpot(ax, a, b, cy)
    elif symbol == "friction":                 # two plates and the lining between them
        for x in (cx - 0.06, cx + 0.06):
            ax.plot([x, x], [cy - 0.2, cy + 0.2], color=SCHEMATIC_INK, lw=2.2)
        ax.plot([a, cx - 0.06], [cy, cy], color=SCHEMATIC_INK, lw=1.0)
        ax.plot([cx + 0.06, b], [cy, cy], color=SCHEMATIC_INK, lw=1.0)
    elif symbol in ("spring_damper", "clutch"):
        for x in (a + 0.08, b - 0.08):
            ax.plot([x, x], [cy - 0.14, cy + 0.14], color=SCHEMATIC_INK, lw=1.0)
        ax.plot([a, a + 0.08], [cy, cy], color=SCHEMATIC_INK, lw=1.0)
        ax.plot([b - 0.08, b], [cy, cy], color=SCHEMATIC_INK, lw=1.0)
        _zigzag(ax, a + 0.08, b - 0.08, cy + 0.14, amp=0.05, n=5)
        if symbol == "spring_damper":
            _dashpot(ax, a + 0.08, b - 0.08, cy - 0.14, w=0.05)
        else:                          # friction: two plates pressed on a lining
            ax.plot([a + 0.08, cx - 0.03], [cy - 0.14, cy - 0.14], color=SCHEMATIC_INK, lw=1.0)
            ax.plot([cx + 0.03, b - 0.08], [cy - 0.14, cy - 0.14], color=SCHEMATIC_INK, lw=1.0)
            ax.add_patch(Rectangle((cx - 0.03, cy - 0.21), 0.06, 0.14, facecolor=SCHEMATIC_INK, lw=0))
    elif symbol == "mesh":                    # vertical: mesh stiffness, then the backlash gap
        ax.plot([cx, cx], [cy + _HALF, cy + 0.3], color=SCHEMATIC_INK, lw=1.0)
        _zigzag(ax, cy + 0.3, cy - 0.02, cx, amp=0.05, n=4, vertical=True)
        ax.plot([cx - 0.1, cx + 0.1], [cy - 0.02, cy - 0.02], color=SCHEMATIC_INK, lw=1.4)
        ax.plot([cx - 0.1, cx - 0.1, cx + 0.1, cx + 0.1], [cy - 0.2, cy - 0.09, cy - 0.09, cy - 0.2],
                color=SCHEMATIC_INK, lw=1.0)
        ax.plot([cx, cx], [cy - 0.2, cy - _HALF], color=SCHEMATIC_INK, lw=1.0)
    elif symbol == "gear":
        for dy in (0.16, -0.16):
            ax.add_patch(Circle((cx, cy + dy), 0.15, facecolor="white", edgecolor=SCHEMATIC_INK, lw=1.0))
    elif symbol == "drag":
        _dashpot(ax, a, b - 0.06, cy)
        _ground(ax, b - 0.06, cy)
    elif symbol == "ground":
        _ground(ax, cx, cy)
    elif symbol == "torque":
        ax.add_patch(FancyArrowPatch((cx + 0.2, cy - 0.18), (cx + 0.2, cy + 0.18), connectionstyle="arc3,rad=-1.2",
                                     arrowstyle="-|>", mutation_scale=9, color=SCHEMATIC_INK, lw=1.0))
        ax.text(cx - 0.12, cy, "T(t)", ha="center", va="center", fontsize=7)
    elif symbol == "signal":
        ax.add_patch(Rectangle((cx - 0.22, cy - 0.13), 0.44, 0.26, facecolor="white", edgecolor=SCHEMATIC_INK, lw=0.8,
                               ls="--"))
        ax.text(cx, cy, "y(t)", ha="center", va="center", fontsize=6.5)
    elif symbol == "motion":
        ax.add_patch(Circle((cx, cy), 0.18, facecolor="white", edgecolor=SCHEMATIC_INK, lw=1.0))
        ax.text(cx, cy, "ω(t)", ha="center", va="center", fontsize=7)
    else:
        ax.add_patch(Rectangle((a + 0.05, cy - 0.15), 2 * _HALF - 0.1, 0.3, facecolor="white",
                               edgecolor=SCHEMATIC_INK, lw=1.0))
        ax.text(cx, cy, text, ha="center", va="center", fontsize=6)


def _anchor(p, port: str, toward: tuple[float, float], centre: tuple[float, float], disc_height: float):
    """Where a connection meets component ``p`` at ``port``, seen from the other end ``toward``."""
    cx, cy = centre
    if p.symbol == "disc":
        if abs(toward[0] - cx) < 1e-9:                         # straight above or below
            return cx, cy + (disc_height / 2 if toward[1] > cy else -disc_height / 2)
        return (cx - 0.07, cy) if toward[0] < cx else (cx + 0.07, cy)
    if p.vertical:
        return cx, cy + (_HALF if port == "flange_a" else -_HALF)
    if port == "flange_b":
        return cx + _HALF, cy
    if port == "flange_a":
        return cx - _HALF, cy
    return (cx - _HALF, cy) if toward[0] <= cx else (cx + _HALF, cy)   # a one-flange element


def plot_schematic(schematic, path, *, disc_heights: Mapping[str, float] | None = None):
    """The driveline of :func:`gearrattle.analysis.schematic.layout`: each component's symbol at its
    place, labelled with its name, its type and its first parameters (SI), and every connection as
    a line (an elbow where the ends are on different rows).  ``disc_heights``: the drawn height of
    each disc (data units; default 0.6), e.g. growing with the inertia.  Text stays text in SVG."""
    sx, sy = SCHEMATIC_PITCH
    placed = schematic.placed
    heights = {n: (disc_heights or {}).get(n, 0.6) for n in placed}
    centre = {n: (p.x * sx, -p.y * sy) for n, p in placed.items()}
    cols, rows = schematic.size
    fig = new_figure((max(3.0, cols * sx * SCHEMATIC_INCH), max(2.0, rows * sy * SCHEMATIC_INCH + 0.4)))
    ax = fig.add_axes((0.0, 0.0, 1.0, 0.92))
    ax.set_axis_off()
    ax.set_aspect("equal")
    for (ca, pa), (cb, pb) in schematic.connections:
        signal = (ca, pa) in schematic.signal_ports or (cb, pb) in schematic.signal_ports
        if signal:           # from the source's lower edge to the top of what it drives
            xa, ya, xb, yb = centre[ca][0], centre[ca][1], centre[cb][0], centre[cb][1]
            ya, yb = (ya - 0.13, yb + 0.2) if ya > yb else (ya + 0.2, yb - 0.13)
        else:
            xa, ya = _anchor(placed[ca], pa, centre[cb], centre[ca], heights[ca])
            xb, yb = _anchor(placed[cb], pb, centre[ca], centre[cb], heights[cb])
        elbow = abs(ya - yb) > 1e-9 and abs(xa - xb) > 1e-9
        ax.plot([xa, xb, xb] if elbow else [xa, xb], [ya, ya, yb] if elbow else [ya, yb], color=SCHEMATIC_INK,
                lw=0.8 if signal else 1.0, ls="--" if signal else "-")
    for name, p in placed.items():
        cx, cy = centre[name]
        lines = schematic.labels.get(name, [name])
        _glyph(ax, p.symbol, cx, cy, p.vertical, heights[name], lines[1] if len(lines) > 1 else name)
        if p.vertical or p.symbol == "gear":          # beside it: the shaft line runs through top and bottom
            x_text, ha, y_name, y_rest = cx + 0.2, "left", cy + 0.3, cy + 0.22
        elif p.symbol == "disc":                       # off the centre line, where a mesh may hang
            x_text, ha, y_name, y_rest = cx + 0.1, "left", cy + heights[name] / 2 + 0.04, cy - heights[name] / 2 - 0.04
        elif p.symbol == "signal":                     # its line leaves downwards
            x_text, ha, y_name, y_rest = cx + 0.26, "left", cy + 0.17, cy + 0.1
        else:                                          # all below: a signal may come in from above
            x_text, ha, y_name, y_rest = cx, "center", cy - 0.25, cy - 0.42
        ax.text(x_text, y_name, lines[0], ha=ha, va="top" if y_rest < y_name - 0.1 else "bottom", fontsize=7,
                fontweight="bold")
        ax.text(x_text, y_rest, "\n".join(lines[1:]), ha=ha, va="top", fontsize=5.5, color="#333333",
                linespacing=1.15)
    xs = [c[0] for c in centre.values()]
    ys = [c[1] for c in centre.values()]
    ax.set_xlim(min(xs) - 0.75, max(xs) + 0.95)
    ax.set_ylim(min(ys) - 0.95, max(ys) + 0.55)
    fig.suptitle(schematic.title, fontsize=9)
    import matplotlib
    with matplotlib.rc_context({"svg.fonttype": "none"}):          # SVG labels stay searchable text
        return save_figure(fig, path, dpi=DPI * 1.5, tight=False)   # the axes fill the figure on purpose


# --------------------------------------------------------------------------------------------
#: SI unit -> (display unit, factor) on the axes of :func:`plot_result`
DISPLAY_UNITS = {"m": ("µm", UM), "m/s": ("mm/s", MM)}
#: the most panels one figure of :func:`plot_result` holds
MAX_SIGNALS = 12
#: the formats :func:`plot_result` writes (from the file's suffix)
FIGURE_FORMATS = ("png", "svg", "pdf")


def default_signals(result) -> list[str]:
    """What :func:`plot_result` shows without ``signals``: each declared mesh's s, else the first
    angle and speed states."""
    meshes = [f"{m}.s" for m in result.info.get("analysis", {}).get("meshes", []) if f"{m}.s" in result.names]
    return meshes or list(result.names[:2])


def backlash_of(result, signal: str) -> float | None:
    """The flank position of ``signal`` (its SI unit) when it is a declared mesh's s [m] or relative
    angle [rad]: b, or b / r_S, from the run's own parameters; else None."""
    params = result.parameters
    for m in result.info.get("analysis", {}).get("meshes", []):
        b = params.get(f"{m}.b")
        if b is None:
            continue
        if signal == f"{m}.s":
            return b
        if signal == f"{m}.phi_rel" and params.get(f"{m}.r_S"):
            return b / params[f"{m}.r_S"]
    return None


def check_figure_path(path) -> None:
    fmt = Path(path).suffix[1:].lower()
    if fmt not in FIGURE_FORMATS:
        raise UserError(f"{path}: write a figure as {', '.join('.' + f for f in FIGURE_FORMATS)}")


def plot_result(result, signals: Sequence[str] | None = None, path=None):
    """One panel per signal of ``result`` (a :class:`gearrattle.results.Result`) over time, in the
    order given (default :func:`default_signals`), each y axis labelled with its name and display
    unit (m as µm, m/s as mm/s, else SI); a declared mesh's s (or relative angle) gets its flanks at
    ±b from the run's parameters.  Written to ``path`` (.png, .svg, .pdf) when given; returns the figure.
    Unknown signals raise the Result's one-line UnknownNameError; more than :data:`MAX_SIGNALS` or
    another suffix a UserError (a ValueError)."""
    signals = list(signals) if signals else default_signals(result)
    if not 1 <= len(signals) <= MAX_SIGNALS:
        raise UserError(f"plot {len(signals)} signals: give 1 to {MAX_SIGNALS} per figure")
    if path is not None:
        check_figure_path(path)
    data = [np.asarray(result[n], dtype=float) for n in signals]       # unknown names fail before drawing
    units = result.units
    t = _arr(result.t)
    fig = new_figure((PANEL_WIDTH, PANEL_HEIGHT * len(signals) + FRAME_HEIGHT))
    axes = fig.subplots(len(signals), 1, squeeze=False, sharex=True)[:, 0]
    for ax, name, y in zip(axes, signals, data):
        unit = units.get(name, "") or "1"
        shown, factor = DISPLAY_UNITS.get(unit, (unit, 1.0))
        ax.plot(t, y * factor, lw=0.6, color="C0")
        b = backlash_of(result, name)
        if b is not None:
            _flank_lines(ax, b * factor / UM)                          # drawn at ±b in display units
            legend_right(ax)
        ax.set_ylabel(f"{name} [{shown}]")
        ax.grid(True, alpha=GRID_ALPHA)
    if t.size > 1:
        axes[0].set_xlim(t[0], t[-1])
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"{result.layout.name}: {result.method}" if result.method else result.layout.name)
    if path is None:
        fig.tight_layout()
        return fig
    return save_figure(fig, path)


# --------------------------------------------------------------------------------------------
# Campbell diagram (gearrattle campbell)
# --------------------------------------------------------------------------------------------
#: the colour of the engine-order lines and of the crossings
ORDER_COLOUR = "0.45"
CROSSING_COLOUR = "C3"
ORDER_DASHES = ("--", "-.", ":")


def plot_campbell(speeds_rpm, frequencies_hz, orders, crossings, path, *, fmax: float | None = None,
                  title: str = ""):
    """Natural frequencies (Hz; rows per speed, columns per mode, NaN where absent) against engine
    speed (rev/min), each engine order as a dashed line f = order * speed / 60 labelled at its end,
    ``crossings`` (records with ``speed_rpm`` and ``frequency_hz``) marked and labelled with their
    speed.  The frequency axis ends at ``fmax`` (default 1.15 times the highest order's frequency at
    the top speed); the modes above it are counted in the title."""
    n = _arr(speeds_rpm)
    F = np.asarray(frequencies_hz, dtype=float).reshape(len(n), -1)
    top = fmax if fmax is not None else 1.15 * max(orders) * n[-1] / 60.0
    fig = new_figure(SINGLE_SIZE)
    ax = fig.subplots()
    shown = [k for k in range(F.shape[1]) if np.nanmin(F[:, k]) <= top]
    for k in shown:
        ax.plot(n, F[:, k], lw=1.6, color="C0", label="natural frequencies" if k == shown[0] else None)
    for order, dash in zip(orders, itertools.cycle(ORDER_DASHES)):
        ax.plot(n, order * n / 60.0, ls=dash, lw=0.9, color=ORDER_COLOUR, label=f"order {order:g}")
        end = min(n[-1], top * 60.0 / order)
        ax.text(end, order * end / 60.0, f" {order:g}", color=ORDER_COLOUR, fontsize=8, va="bottom", ha="right")
    cross = [c for c in crossings if c["frequency_hz"] <= top]
    if cross:
        ax.plot([c["speed_rpm"] for c in cross], [c["frequency_hz"] for c in cross], "o", ms=6, mfc="none",
                mec=CROSSING_COLOUR, mew=1.4, label="crossings")
        for c in cross:
            ax.annotate(f"{c['speed_rpm']:.0f}", (c["speed_rpm"], c["frequency_hz"]), xytext=(4, -10),
                        textcoords="offset points", fontsize=7, color=CROSSING_COLOUR)
    ax.set_xlim(n[0], n[-1])
    ax.set_ylim(0.0, top)
    ax.set_xlabel("engine speed [rev/min]")
    ax.set_ylabel("frequency [Hz]")
    ax.grid(True, alpha=GRID_ALPHA)
    legend_right(ax)
    hidden = F.shape[1] - len(shown)
    ax.set_title(title + (f" ({hidden} mode{'s' if hidden != 1 else ''} above {top:.0f} Hz not shown)"
                          if hidden else ""), fontsize=10)
    return save_figure(fig, path)


# --------------------------------------------------------------------------------------------
# Frequency response (gearrattle frf)
# --------------------------------------------------------------------------------------------
def plot_frf(freqs_hz, displacement: Mapping[str, object], modes_hz, path, *, input_unit: str = "N*m",
             title: str = ""):
    """Two log-log panels over frequency (Hz): each mesh's line-of-action displacement per unit input
    (``displacement[mesh]``, complex m per ``input_unit``, shown in µm) and its relative acceleration
    (-w^2 s, m/s² per unit); the natural frequencies ``modes_hz`` in the range as dotted lines."""
    f = _arr(freqs_hz)
    w2 = (2 * np.pi * f) ** 2
    fig = new_figure((PANEL_WIDTH, 2 * PANEL_HEIGHT + FRAME_HEIGHT))
    ax_s, ax_a = fig.subplots(2, 1, sharex=True)
    for k, (mesh, h) in enumerate(displacement.items()):
        mag = np.abs(np.asarray(h, dtype=complex).ravel())
        ax_s.loglog(f, mag * UM, lw=1.0, color=f"C{k}", label=mesh)
        ax_a.loglog(f, mag * w2, lw=1.0, color=f"C{k}", label=mesh)
    shown = [fm for fm in modes_hz if f[0] <= fm <= f[-1]]
    for ax in (ax_s, ax_a):
        for j, fm in enumerate(shown):
            ax.axvline(fm, color=ORDER_COLOUR, ls=":", lw=0.9, label="natural frequencies" if j == 0 else None)
        ax.grid(True, which="both", alpha=GRID_ALPHA)
        legend_right(ax)
    for fm in shown:
        ax_s.text(fm, 0.98, f"{fm:.0f} Hz ", color=ORDER_COLOUR, fontsize=7, va="top", ha="right", rotation=90,
                  transform=ax_s.get_xaxis_transform())
    shown_unit = {"N*m": "N·m", "rad/s": "rad/s"}.get(input_unit, input_unit)
    ax_s.set_ylabel(f"|s| per input [µm/({shown_unit})]")
    ax_a.set_ylabel(f"|s''| per input [(m/s²)/({shown_unit})]")
    ax_a.set_xlabel("frequency [Hz]")
    ax_a.set_xlim(f[0], f[-1])
    fig.suptitle(title, fontsize=10)
    return save_figure(fig, path)


# --------------------------------------------------------------------------------------------
# Energy budget (gearrattle simulate --energy, gearrattle plot --energy)
# --------------------------------------------------------------------------------------------
#: the colours of energy fed in (input and parametric work), lost, and stored
BUDGET_COLOUR = {"in": "C2", "out": "C3", "stored": "C0"}


def plot_energy_budget(budget, path, *, title: str = ""):
    """One horizontal bar per term of an ``EnergyBudget`` (gearrattle.analysis.energy) at the end of
    the run, on a log scale of |E| (J) as the terms span decades: the input work, each element's
    parametric work, each component's loss, the change of the stored energy; the colour says whether
    a term feeds the driveline, takes from it or is stored, the residual of the balance is in the title."""
    rows = [("input work", budget.input_work)]
    rows += [(f"parametric work, {n}", e) for n, e in budget.parametric.items()]
    rows += [(f"loss, {n}", -e) for n, e in budget.losses.items()]
    rows.append(("stored (kinetic + elastic) change", budget.stored_change))
    rows = [(label, e) for label, e in rows if e != 0]
    kind = ["stored" if lab.startswith("stored") else ("in" if e > 0 else "out") for lab, e in rows]
    fig = new_figure((PANEL_WIDTH, 0.35 * len(rows) + 1.6))
    ax = fig.subplots()
    y = np.arange(len(rows))[::-1]
    mags = np.array([abs(e) for _, e in rows])
    ax.barh(y, mags, color=[BUDGET_COLOUR[k] for k in kind], height=0.6)
    for yi, (label, e) in zip(y, rows):
        ax.text(abs(e), yi, f" {e:+.4g} J", va="center", fontsize=7)
    ax.set_yticks(y, [label for label, _ in rows], fontsize=8)
    ax.set_xscale("log")
    ax.set_xlim(mags.min() / 3, mags.max() * 30)
    ax.set_xlabel("|energy| at the end of the run [J]")
    ax.grid(True, axis="x", which="both", alpha=GRID_ALPHA)
    from matplotlib.patches import Patch
    legend_right(ax, handles=[Patch(color=BUDGET_COLOUR["in"], label="fed in (+)"),
                              Patch(color=BUDGET_COLOUR["out"], label="taken out (-)"),
                              Patch(color=BUDGET_COLOUR["stored"], label="stored")])
    ax.set_title((title + ": " if title else "") + f"{budget.t_end:g} s, balance residual "
                 f"{budget.residual:.2g} of the input work", fontsize=10)
    return save_figure(fig, path)


# --------------------------------------------------------------------------------------------
# Run-up (gearrattle runup)
# --------------------------------------------------------------------------------------------
#: the dynamic range of a waterfall's colours [dB]
WATERFALL_RANGE_DB = 60.0


def plot_waterfall(rows, mesh: str, path, *, fmax: float | None = None, unit: str = "m/s²", title: str = ""):
    """The waterfall of ``mesh`` in ``rows`` (gearrattle.analysis.runup.RunupRows): amplitude in dB re
    1 ``unit`` over engine speed (rev/min, x) and frequency (Hz, y), the top :data:`WATERFALL_RANGE_DB`
    coloured, each tracked order's line f = order * speed / 60 dashed and labelled."""
    n, f = _arr(rows.speed_rpm), _arr(rows.frequencies_hz)
    top = fmax if fmax is not None else min(f[-1], 1.5 * max(rows.orders[mesh]) * n.max() / 60.0)
    keep = f <= top
    amp = np.asarray(rows.waterfall[mesh], dtype=float)[:, keep]
    db = 20 * np.log10(np.maximum(amp, 1e-300))
    fig = new_figure(SINGLE_SIZE)
    ax = fig.subplots()
    im = ax.pcolormesh(n, f[keep], db.T, shading="nearest", cmap="viridis", vmin=db.max() - WATERFALL_RANGE_DB,
                       vmax=db.max(), rasterized=True)
    for order, dash in zip(rows.orders[mesh], itertools.cycle(ORDER_DASHES)):
        ax.plot(n, order * n / 60.0, ls=dash, lw=0.9, color="w")
        end = min(n.max(), top * 60.0 / order)
        ax.text(end, order * end / 60.0, f"{order:g} ", color="w", fontsize=8, va="bottom", ha="right")
    ax.set_xlim(n.min(), n.max())
    ax.set_ylim(0.0, top)
    ax.set_xlabel("engine speed [rev/min]")
    ax.set_ylabel("frequency [Hz]")
    cb = fig.colorbar(im, ax=ax)
    cb.set_label(f"{mesh} s'' amplitude [dB re 1 {unit}]", fontsize=8)
    ax.set_title(title or f"{mesh}: relative acceleration along the line of action (orders dashed)", fontsize=10)
    return save_figure(fig, path)


def plot_order_cuts(rows, path, *, unit: str = "m/s²", title: str = ""):
    """One panel per mesh: the amplitude of each tracked order (``unit``) against engine speed."""
    meshes = list(rows.orders)
    fig, panels = _mesh_panels(meshes, PANEL_HEIGHT, None)
    n = _arr(rows.speed_rpm)
    for ax, m in panels:
        for k, (order, amp) in enumerate(rows.orders[m].items()):
            ax.semilogy(n, np.maximum(_arr(amp), 1e-300), lw=1.0, color=f"C{k}", label=f"order {order:g}")
        ax.set_ylabel(f"s'' order amplitude [{unit}]")
        ax.set_xlim(n.min(), n.max())
        ax.grid(True, which="both", alpha=GRID_ALPHA)
        legend_right(ax)
    panels[-1][0].set_xlabel("engine speed [rev/min]")
    fig.suptitle(title or "order cuts of the relative acceleration", fontsize=10)
    return save_figure(fig, path)


def plot_rattle_vs_speed(rows, path, *, title: str = ""):
    """Two panels against engine speed: each mesh's G.I. and its impact rate (both flanks, 1/s)."""
    fig = new_figure((PANEL_WIDTH, 2 * PANEL_HEIGHT + FRAME_HEIGHT))
    ax_gi, ax_rate = fig.subplots(2, 1, sharex=True)
    n = _arr(rows.speed_rpm)
    for k, m in enumerate(rows.impact_rate):
        if m in rows.gear_index:
            ax_gi.plot(n, _arr(rows.gear_index[m]), lw=1.0, marker=".", color=f"C{k}", label=m)
        ax_rate.plot(n, _arr(rows.impact_rate[m]), lw=1.0, marker=".", color=f"C{k}", label=m)
    ax_gi.set_ylabel("G.I. [-]")
    ax_rate.set_ylabel("impact rate [1/s]")
    ax_rate.set_xlabel("engine speed [rev/min]")
    ax_rate.set_xlim(n.min(), n.max())
    for ax in (ax_gi, ax_rate):
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=GRID_ALPHA)
        legend_right(ax)
    fig.suptitle(title or "rattle against engine speed", fontsize=10)
    return save_figure(fig, path)
