"""The paper's figures (section VI, Figs 2-11) as PNG files, from plain data.

Every ``plot_*`` function takes a :class:`~isac_mission.solution.Solution` (and/or plain arrays or
row dicts), writes exactly one PNG and returns its path. Nothing here calls a solver: feasibility
maps, sweeps and hover optima are computed elsewhere and passed in.

Matplotlib is used through :class:`matplotlib.figure.Figure` with the Agg canvas only (no pyplot
state, no display needed, safe to call from worker threads). It is imported lazily, so importing
this module is cheap; :func:`heatmap_grid` and :func:`ground_beampattern_db` (the ground
beampattern over a grid, evaluated with :mod:`channel`) are shared with :mod:`isac_mission.flight.recording`.

Conventions follow the paper's figures: users are carmine ``x`` labelled with their rate
[bps/Hz], the sensing area is a red rectangle with its sample points as red dots, the UAV location
is a green ``+``, trajectories are dashed black lines. Slots are numbered from 0 (the paper counts
from 1).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..model import channel
from ..solution import Solution

#: Colours used throughout (the paper's legend words).
USER_COLOR = "#c2185b"       # carmine
SENSING_COLOR = "red"
UAV_COLOR = "#00a000"        # green "+"
#: Gains below this floor are shown at the floor [dB] (nulls of the beampattern are -inf).
GAIN_FLOOR_DB = -120.0
#: Dynamic range of the heat maps [dB] below their maximum.
HEATMAP_RANGE_DB = 40.0
#: Largest number of grid cells along one axis when the step is chosen automatically.
AUTO_GRID_CELLS = 100
DEFAULT_MARGIN_M = 100.0


# ------------------------------------------------------------------------------ shared helpers
def heatmap_extent(solution: Solution, extent_m: Any = None) -> tuple[tuple[float, float], tuple[float, float]]:
    """The ground area ``((x0, x1), (y0, y1))`` [m] of the heat maps.

    ``extent_m`` if given; else the scenario's ``[search]`` area if it has one; else the bounding
    box of users, sensing points, trajectory, start and end with a 100 m margin.
    """
    if extent_m is not None:
        (x0, x1), (y0, y1) = extent_m
        return (float(x0), float(x1)), (float(y0), float(y1))
    sc = solution.scenario
    if sc.search_given:
        return ((float(sc.search_x_m[0]), float(sc.search_x_m[1])),
                (float(sc.search_y_m[0]), float(sc.search_y_m[1])))
    pts = np.vstack([solution.users, solution.targets, solution.q,
                     np.atleast_2d(solution.start_m), np.atleast_2d(solution.end_m)])
    lo = pts.min(axis=0) - DEFAULT_MARGIN_M
    hi = pts.max(axis=0) + DEFAULT_MARGIN_M
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def heatmap_grid(solution: Solution, extent_m: Any = None,
                 step_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Grid axes ``(xs, ys)`` [m] over :func:`heatmap_extent`.

    ``step_m`` None picks a step giving at most ``AUTO_GRID_CELLS`` cells along the longer side.
    Both ends of each axis are included.
    """
    (x0, x1), (y0, y1) = heatmap_extent(solution, extent_m)
    if step_m is None:
        step_m = max(x1 - x0, y1 - y0, 1e-9) / AUTO_GRID_CELLS
    if not step_m > 0:
        raise ValueError(f"heat map step must be > 0, got {step_m}")

    def axis(lo: float, hi: float) -> np.ndarray:
        n = int(math.floor((hi - lo) / step_m + 1e-9)) + 1
        ax = lo + step_m * np.arange(n)
        return ax if ax[-1] >= hi - 1e-9 else np.append(ax, hi)

    return axis(x0, x1), axis(y0, y1)


def ground_beampattern(solution: Solution, n: int, xs: np.ndarray, ys: np.ndarray, *,
                       position_m: Sequence[float] | None = None,
                       altitude_m: float | None = None) -> np.ndarray:
    """Linear beampattern gain a^H G a (eq. 9) of slot ``n``'s beams over the ground grid.

    Returns ``(len(ys), len(xs))``: row i is y = ys[i], column j is x = xs[j]. The UAV is at
    ``solution.q[n]`` and altitude H unless ``position_m`` / ``altitude_m`` are given (a flown
    position). Evaluated with :mod:`channel`.
    """
    gx, gy = np.meshgrid(np.asarray(xs, float), np.asarray(ys, float))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    q = solution.q[n] if position_m is None else np.asarray(position_m, dtype=float)[:2]
    H = solution.altitude_m if altitude_m is None else float(altitude_m)
    a = solution.scenario.channel.at_altitude(H).steering(q, pts)
    g = channel.beampattern_gains(a, solution.w[n], solution.Rs[n])
    return g.reshape(gx.shape)


def to_db(x: Any, floor_db: float = GAIN_FLOOR_DB) -> np.ndarray:
    """10 log10(x), with values <= 10^(floor/10) (including 0) clipped to ``floor_db``."""
    x = np.asarray(x, dtype=float)
    return 10.0 * np.log10(np.maximum(x, 10.0 ** (floor_db / 10.0)))


def ground_beampattern_db(solution: Solution, n: int, xs: np.ndarray, ys: np.ndarray,
                          **kw: Any) -> np.ndarray:
    """:func:`ground_beampattern` in dB (clipped at ``GAIN_FLOOR_DB``)."""
    return to_db(ground_beampattern(solution, n, xs, ys, **kw))


def sensing_area(solution: Solution) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """The sensing rectangle ``((x0, x1), (y0, y1))`` from the scenario, else the points' box."""
    if solution.scenario.sensing_area_m is not None:
        return solution.scenario.sensing_area_m
    if solution.J == 0:
        return None
    lo, hi = solution.targets.min(axis=0), solution.targets.max(axis=0)
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


# ------------------------------------------------------------------------------ drawing helpers
def _figure(ncols: int = 1, *, width: float = 6.0, height: float = 5.0):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width * ncols, height), dpi=100, layout="constrained")
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    return fig, list(axes)


def _save(fig, path: str | Path) -> Path:
    from ..outputs import atomic_path
    p = Path(path)
    with atomic_path(p) as tmp:
        fig.savefig(tmp, format="png")
    return p


def _draw_sensing(ax, solution: Solution, *, label: bool = True) -> None:
    from matplotlib.patches import Rectangle

    area = sensing_area(solution)
    if area is not None:
        (x0, x1), (y0, y1) = area
        ax.add_patch(Rectangle((x0, y0), max(x1 - x0, 1e-9), max(y1 - y0, 1e-9), fill=False,
                               edgecolor=SENSING_COLOR, linewidth=1.5,
                               label="sensing area" if label else None))
    if solution.J:
        ax.plot(solution.targets[:, 0], solution.targets[:, 1], ".", color=SENSING_COLOR,
                markersize=4, label="sensing points" if label else None)


def _draw_users(ax, users: np.ndarray, rates: np.ndarray | None = None, *, label: bool = True,
                text_color: str = "black") -> None:
    users = np.asarray(users, dtype=float)
    ax.plot(users[:, 0], users[:, 1], "x", color=USER_COLOR, markersize=8, markeredgewidth=2,
            label="users" if label else None)
    if rates is not None:
        for (x, y), r in zip(users, np.asarray(rates, dtype=float)):
            ax.annotate(f"{r:.2f}", (x, y), textcoords="offset points", xytext=(5, 5),
                        fontsize=8, color=text_color)


def _draw_uav(ax, q: np.ndarray, *, label: str | None = "UAV") -> None:
    q = np.atleast_2d(np.asarray(q, dtype=float))
    ax.plot(q[:, 0], q[:, 1], "+", color=UAV_COLOR, markersize=14, markeredgewidth=2.5,
            label=label)


def _heatmap(ax, xs: np.ndarray, ys: np.ndarray, values_db: np.ndarray, *, label: str,
             vmax: float | None = None, cmap: str = "viridis"):
    finite = values_db[np.isfinite(values_db)]
    top = float(finite.max()) if vmax is None and finite.size else (vmax if vmax is not None else 0.0)
    mesh = ax.pcolormesh(xs, ys, values_db, shading="nearest", cmap=cmap,
                         vmin=top - HEATMAP_RANGE_DB, vmax=top)
    ax.figure.colorbar(mesh, ax=ax, label=label, shrink=0.85)
    return mesh


def _finish_map(ax, xs=None, ys=None, title: str | None = None) -> None:
    if xs is not None and ys is not None:
        ax.set_xlim(float(np.min(xs)), float(np.max(xs)))
        ax.set_ylim(float(np.min(ys)), float(np.max(ys)))
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    if title:
        ax.set_title(title, fontsize=10)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)


# ------------------------------------------------------------------------------ figures
def plot_hover_map(solution: Solution, path: str | Path, *,
                   grid_x_m: Sequence[float] | np.ndarray | None = None,
                   grid_y_m: Sequence[float] | np.ndarray | None = None,
                   gamma_max_map: np.ndarray | None = None,
                   scenario_gamma: float | None = None,
                   optima_m: Iterable[Sequence[float]] = ()) -> Path:
    """Figs 2 and 4: the hover layout and the ground beampattern at the hover point.

    Left panel: the largest feasible Gamma per UAV location ``gamma_max_map`` (``(ny, nx)``,
    linear, over ``grid_x_m`` x ``grid_y_m``; 0 or negative = infeasible for any Gamma) in dB,
    with the feasible region of ``scenario_gamma`` (linear) as a contour; users with their rates
    at the hover point, the sensing area and points, the hover location(s) ``optima_m`` and
    ``solution.q[0]``. Without a map the left panel shows the layout only.
    Right panel: the ground beampattern gain a^H G a [dB] of ``solution``'s slot-0 beams.
    """
    fig, (ax0, ax1) = _figure(2)
    gx = None if grid_x_m is None else np.asarray(grid_x_m, dtype=float)
    gy = None if grid_y_m is None else np.asarray(grid_y_m, dtype=float)
    if gamma_max_map is not None:
        if gx is None or gy is None:
            raise ValueError("gamma_max_map needs grid_x_m and grid_y_m")
        gmap = np.asarray(gamma_max_map, dtype=float)
        if gmap.shape != (gy.size, gx.size):
            raise ValueError(f"gamma_max_map has shape {gmap.shape}, expected (ny, nx) = "
                             f"({gy.size}, {gx.size})")
        gdb = np.where(gmap > 0, 10.0 * np.log10(np.where(gmap > 0, gmap, 1.0)), np.nan)
        if np.any(np.isfinite(gdb)):
            _heatmap(ax0, gx, gy, gdb, label="largest feasible Γ [dB]", cmap="magma")
        if scenario_gamma is not None and scenario_gamma > 0 and np.any(np.isfinite(gdb)):
            level = 10.0 * math.log10(scenario_gamma)
            lo, hi = np.nanmin(gdb), np.nanmax(gdb)
            if lo < level < hi:
                ax0.contour(gx, gy, np.nan_to_num(gdb, nan=lo - 1.0), levels=[level],
                            colors="cyan", linewidths=1.5)
                ax0.plot([], [], color="cyan", label=f"feasible region, Γ = {level:.1f} dB")
    xs, ys = heatmap_grid(solution) if gx is None or gy is None else (gx, gy)
    _draw_sensing(ax0, solution)
    _draw_users(ax0, solution.users, solution.rates[0])
    opt = np.asarray(list(optima_m), dtype=float).reshape(-1, 2)
    _draw_uav(ax0, np.vstack([opt, solution.q[:1]]), label="hover location")
    title = f"{solution.design}: hover at ({solution.q[0, 0]:.0f}, {solution.q[0, 1]:.0f}) m, " \
            f"sum rate {solution.weighted_sum_rates[0]:.2f} bps/Hz"
    _finish_map(ax0, xs, ys, title)

    bp = ground_beampattern_db(solution, 0, xs, ys)
    _heatmap(ax1, xs, ys, bp, label="beampattern gain [dB]")
    _draw_sensing(ax1, solution)
    _draw_users(ax1, solution.users, solution.rates[0], text_color="white")
    _draw_uav(ax1, solution.q[:1])
    _finish_map(ax1, xs, ys, "beampattern gain at the hover point")
    return _save(fig, path)


def plot_trajectory(solutions: Mapping[str, Solution], path: str | Path) -> Path:
    """Fig. 6: trajectories of several designs, with slot markers, start and end.

    Users and the sensing area are taken from the first solution.
    """
    if not solutions:
        raise ValueError("plot_trajectory needs at least one solution")
    fig, (ax,) = _figure(1, width=7.0, height=6.0)
    first = next(iter(solutions.values()))
    _draw_sensing(ax, first)
    _draw_users(ax, first.users)
    markers = "os^vD<>ph*"
    for i, (label, sol) in enumerate(solutions.items()):
        q = sol.q
        ax.plot(q[:, 0], q[:, 1], "-", marker=markers[i % len(markers)], markersize=4,
                linewidth=1.2, label=f"{label} ({sol.avg_weighted_sum_rate:.2f} bps/Hz)")
    ax.plot(*first.start_m, "s", color="black", markersize=8, fillstyle="none", label="start")
    ax.plot(*first.end_m, "D", color="black", markersize=8, fillstyle="none", label="end")
    pts = np.vstack([first.users, first.targets] + [s.q for s in solutions.values()])
    lo, hi = pts.min(axis=0) - 50.0, pts.max(axis=0) + 50.0
    _finish_map(ax, np.array([lo[0], hi[0]]), np.array([lo[1], hi[1]]), "UAV trajectories")
    return _save(fig, path)


def plot_convergence(solution: Solution, path: str | Path) -> Path:
    """Fig. 5: the objective ``solution.history[i]`` against the outer iteration i (from 0)."""
    fig, (ax,) = _figure(1, width=6.0, height=4.0)
    h = np.asarray(solution.history, dtype=float)
    if h.size:
        ax.plot(np.arange(h.size), h, "o-", markersize=4)
    else:
        ax.text(0.5, 0.5, "no iteration history", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_xlabel("outer iteration")
    ax.set_ylabel("max-min gain / d²" if solution.design == "sensing-only"
                  else "average sum rate [bps/Hz]")
    ax.set_title(f"convergence ({solution.design}, {solution.mode})", fontsize=10)
    ax.grid(True, alpha=0.3)
    return _save(fig, path)


def plot_beampattern_slot(solution: Solution, n: int, path: str | Path, *,
                          extent_m: Any = None, step_m: float | None = None) -> Path:
    """Figs 7-9: ground beampattern [dB] at slot ``n`` with the trajectory, UAV and user rates."""
    if not 0 <= n < solution.N:
        raise IndexError(f"slot {n} out of range 0..{solution.N - 1}")
    fig, (ax,) = _figure(1, width=6.5, height=5.5)
    xs, ys = heatmap_grid(solution, extent_m, step_m)
    _heatmap(ax, xs, ys, ground_beampattern_db(solution, n, xs, ys),
             label="beampattern gain [dB]")
    ax.plot(solution.q[:, 0], solution.q[:, 1], "--", color="black", linewidth=1.2,
            label="trajectory")
    _draw_sensing(ax, solution)
    _draw_users(ax, solution.users, solution.rates[n], text_color="white")
    _draw_uav(ax, solution.q[n])
    _finish_map(ax, xs, ys, f"{solution.design}: slot {n}, "
                f"sum rate {solution.weighted_sum_rates[n]:.2f} bps/Hz")
    return _save(fig, path)


def plot_sweep(rows: Sequence[Mapping[str, Any]], path: str | Path, *, x: str,
               xlabel: str) -> Path:
    """Figs 3, 10, 11: average sum rate against the swept parameter ``x``, one line per design.

    ``rows`` are dicts with keys ``design``, ``x``, ``avg_weighted_sum_rate`` and ``feasible``.
    Infeasible points are not dropped: they are drawn as ``x`` markers along the bottom of the
    axes (one row per design, in its colour), with one "infeasible" legend entry, and break
    the line.
    Rows with a non-finite x (e.g. Gamma = -inf dB, the comm-only limit) are drawn as
    horizontal dotted reference lines.
    """
    fig, (ax,) = _figure(1, width=6.5, height=4.5)
    designs: dict[str, list[Mapping[str, Any]]] = {}
    for r in rows:
        designs.setdefault(str(r["design"]), []).append(r)
    any_infeasible = False
    for i, (design, rs) in enumerate(designs.items()):
        color = f"C{i % 10}"
        finite = sorted((r for r in rs if _finite(r[x])), key=lambda r: float(r[x]))
        xv = np.array([float(r[x]) for r in finite])
        ok = np.array([bool(r.get("feasible", True)) and _finite(r.get("avg_weighted_sum_rate"))
                       for r in finite], dtype=bool)
        yv = np.array([float(r["avg_weighted_sum_rate"]) if o else np.nan
                       for r, o in zip(finite, ok)])
        ax.plot(xv, yv, "o-", color=color, markersize=4, label=design)
        if np.any(~ok):
            any_infeasible = True
            # x in data, y in axes coordinates: stacked just above the bottom, one row per design
            ax.plot(xv[~ok], np.full(int((~ok).sum()), 0.025 + 0.04 * i), "x", color=color,
                    markersize=9, markeredgewidth=2, clip_on=False, zorder=5,
                    transform=ax.get_xaxis_transform())
        for r in rs:
            if not _finite(r[x]) and r.get("feasible", True) and _finite(r.get("avg_weighted_sum_rate")):
                what = "Γ = 0" if x.startswith("gamma") and float(r[x]) < 0 else f"{x} = {r[x]}"
                ax.axhline(float(r["avg_weighted_sum_rate"]), color=color, linestyle=":",
                           linewidth=1.0, label=f"{design} ({what})")
    if any_infeasible:
        ax.plot([], [], "x", color="gray", markersize=9, markeredgewidth=2,
                label="infeasible")
    ax.set_ylim(bottom=0.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("average sum rate [bps/Hz]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_hover_locations(rows: Sequence[Mapping[str, Any]], path: str | Path, *,
                         solution: Solution | None = None,
                         users_m: np.ndarray | None = None,
                         sensing_area_m: Any = None) -> Path:
    """Fig. 2: hover location per Gamma (rows with ``gamma_db``, ``x_m``, ``y_m``).

    Several rows may share a Gamma (the paper's two symmetric optima); rows without a finite
    location (infeasible Gamma) are skipped. ``gamma_db`` = -inf is labelled "Γ = 0".

    Users and the sensing area are drawn from ``solution`` if given, else from ``users_m``
    ``(K, 2)`` and ``sensing_area_m`` ``((x0, x1), (y0, y1))`` if given.
    """
    from matplotlib.patches import Rectangle

    fig, (ax,) = _figure(1, width=6.5, height=5.5)
    pts = []
    if solution is not None:
        _draw_sensing(ax, solution)
        _draw_users(ax, solution.users)
        pts += [solution.users, solution.targets]
    else:
        if users_m is not None:
            _draw_users(ax, np.asarray(users_m, dtype=float))
            pts.append(np.asarray(users_m, dtype=float))
        if sensing_area_m is not None:
            (x0, x1), (y0, y1) = sensing_area_m
            ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False,
                                   edgecolor=SENSING_COLOR, linewidth=1.5, label="sensing area"))
            pts.append(np.array([[x0, y0], [x1, y1]], dtype=float))
    rows = [r for r in rows if _finite(r.get("x_m")) and _finite(r.get("y_m"))]
    g = np.array([float(r["gamma_db"]) for r in rows])
    xy = np.array([[float(r["x_m"]), float(r["y_m"])] for r in rows]).reshape(-1, 2)
    if xy.size:
        gplot = np.where(np.isfinite(g), g, np.nan)
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=gplot, cmap="plasma", marker="P", s=80,
                        edgecolors="black", linewidths=0.5, label="hover location",
                        plotnonfinite=True)
        if np.any(np.isfinite(g)):
            fig.colorbar(sc, ax=ax, label="Γ [dB]", shrink=0.85)
        for (px, py), gd in zip(xy, g):
            ax.annotate("Γ = 0" if gd == -math.inf else f"{gd:g} dB", (px, py),
                        textcoords="offset points", xytext=(6, -10), fontsize=7)
        pts.append(xy)
    if pts:
        allp = np.vstack(pts)
        lo, hi = allp.min(axis=0) - 50.0, allp.max(axis=0) + 50.0
        _finish_map(ax, np.array([lo[0], hi[0]]), np.array([lo[1], hi[1]]),
                    "hover locations versus Γ")
    else:
        _finish_map(ax, title="hover locations versus Γ")
    return _save(fig, path)


def _finite(v: Any) -> bool:
    try:
        return v is not None and math.isfinite(float(v))
    except (TypeError, ValueError):
        return False
