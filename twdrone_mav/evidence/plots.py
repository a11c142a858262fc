"""The paper's figures from a log, as PNG (matplotlib's Agg canvas; no pyplot, no global state).

position.png  x, y, z vs the reference        attitude.png  psi, theta, phi vs eta_d
thrust.png    f over time                     modes.png     the mode timeline
path_top.png  x-y path with the obstacles     path_side.png x-z path with the obstacles
battery.png   pack voltage and remaining charge (with safety.battery_return / battery_land),
              only where the log has the vehicle's battery (the per-cycle ``battery``)
disturbance.png  the disturbance estimate (only for logs that have it: disturbance.enabled)
sensing.png   what the range sensors saw, top and side, over the path (sensed runs: sensing_plot.py)
Time is the vehicle time t_sim from the first record, in minutes for a run over LONG_S. Modes
have one colour each everywhere: the path is drawn in the colour of the mode it was flown in,
time plots shade the non-O-Ground spans and mark each new leg (a goal given at run time).

A long run is drawn from a decimated stream of its records (decimation.py): an hour's log is
read once and never held whole.
"""
from __future__ import annotations

import math
import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Polygon

from ..model.obstacles import box_axes, inflation as obstacle_inflation
from .decimation import decimate
from .record import CycleRecord
from .sensing_plot import SeenPoints, sensing_figure

MODES = ("O-Ground", "N-Ground", "Flight")
MODE_COLORS = {"O-Ground": "tab:blue", "N-Ground": "tab:orange", "Flight": "tab:red"}
_AXES = "xyz"
LONG_S = 600.0      # a run longer than this (s) has its time axes in minutes


def write_plots(records, obstacles_or_config, out_dir) -> list[str]:
    """Write the figures of ``records`` (CycleRecords, or their logged dicts; any iterable, read
    once and decimated) to ``out_dir``; returns the paths.

    ``obstacles_or_config``: a config dict (as in the log's metadata), a params.Config, or a list
    of obstacles (config Obstacle dataclasses or dicts with center, axis, radius, length).
    """
    seen = SeenPoints(obstacles_or_config)   # every record's frames, before the decimation
    records = decimate(seen.collect(records))
    if not records:
        raise ValueError("no cycle records to plot")
    obstacles, scenario, inflation = _scene(obstacles_or_config)
    d = _arrays(records)
    os.makedirs(out_dir, exist_ok=True)
    figures = {
        "position.png": _position(d),
        "attitude.png": _attitude(d),
        "thrust.png": _thrust(d),
        "path_top.png": _path(d, obstacles, scenario, inflation, (0, 1)),
        "path_side.png": _path(d, obstacles, scenario, inflation, (0, 2)),
        "modes.png": _modes(d),
    }
    if np.any(np.isfinite(d["battery"])):
        figures["battery.png"] = _battery(d, _levels(obstacles_or_config))
    if any(r.disturbance is not None for r in records):
        figures["disturbance.png"] = _disturbance(d, records)
    if len(seen):
        figures["sensing.png"] = sensing_figure(seen.points(), d["xi"], seen.floor_z)
    paths = []
    for name, fig in figures.items():
        path = os.path.join(out_dir, name)
        FigureCanvasAgg(fig)
        fig.savefig(path, dpi=120)
        paths.append(path)
    return paths


# ---- data ---------------------------------------------------------------------------------------
def _get(obj, key, default=None):
    return obj.get(key, default) if isinstance(obj, dict) else getattr(obj, key, default)


def _scene(src):
    """(obstacles, scenario, inflation) from a config dict, a Config, or a list of obstacles."""
    if isinstance(src, (list, tuple)):
        return list(src), None, 0.0
    scenario = _get(src, "scenario") or {}
    vehicle = _get(src, "vehicle") or {}
    d, l = _get(vehicle, "d"), _get(vehicle, "l")
    inflation = obstacle_inflation(d, l) if d is not None and l is not None else 0.0
    return list(_get(scenario, "obstacles", ()) or ()), scenario, inflation


def _levels(src) -> dict:
    """{label: remaining fraction} of the battery levels that act mid-run (0 = off: left out)."""
    safety = {} if isinstance(src, (list, tuple)) else (_get(src, "safety") or {})
    return {label: float(_get(safety, key)) for key, label in
            (("battery_return", "return"), ("battery_land", "land")) if _get(safety, key)}


def _num(v) -> float:
    """A logged number; None (null, or not in the log) reads as NaN."""
    return math.nan if v is None else float(v)


def _vec(v, n=3) -> list[float]:
    """A logged vector; None (not in the log) reads as n NaNs, a null entry as NaN."""
    return [math.nan] * n if v is None else [_num(e) for e in v]


def _arrays(records) -> dict:
    """The records' figures as arrays (records: CycleRecords, or their logged dicts)."""
    records = [CycleRecord.coerce(r) for r in records]
    state = [r.state for r in records]
    command = [r.command for r in records]
    battery = [r.battery for r in records]
    t_sim = np.array([_num(r.t_sim) for r in records])
    t = t_sim - t_sim[0]
    minutes = bool(np.nanmax(t, initial=0.0) > LONG_S)
    return {
        "t": t / 60.0 if minutes else t,
        "t_label": "t [min]" if minutes else "t [s]",
        # where each leg began (a goal given at run time took over)
        "legs": [i for i, r in enumerate(records)
                 if r.reference_change is not None and r.reference_change.purpose is None],
        "xi": np.array([_vec(None if s is None else s.xi) for s in state]),
        "eta": np.array([_vec(None if s is None else s.eta) for s in state]),
        "xi_d": np.array([_vec(None if r.reference is None else r.reference.xi_d) for r in records]),
        "eta_d": np.array([_vec(None if c is None else c.eta_d) for c in command]),
        "f": np.array([math.nan if c is None else _num(c.f) for c in command]),
        "mode": [r.mode for r in records],   # None: a safe-action cycle (no mode)
        # [V, remaining fraction] (NaN: not reported, or a log from before the field)
        "battery": np.array([[math.nan, math.nan] if b is None else [_num(b.voltage), _num(b.remaining)]
                             for b in battery]),
    }


def _spans(modes):
    """[(mode, first index, last index)] of the runs of equal mode."""
    spans, start = [], 0
    for i in range(1, len(modes) + 1):
        if i == len(modes) or modes[i] != modes[start]:
            spans.append((modes[start], start, i - 1))
            start = i
    return spans


# ---- figures --------------------------------------------------------------------------------------
def _shade_modes(ax, d):
    t = d["t"]
    for mode, a, b in _spans(d["mode"]):
        if mode != "O-Ground":
            ax.axvspan(t[a], t[min(b + 1, len(t) - 1)], color=MODE_COLORS.get(mode, "grey"),
                       alpha=0.12, lw=0)
    for i in d["legs"]:
        ax.axvline(t[i], color="tab:purple", lw=0.8, ls=":")


def _mode_legend():
    from matplotlib.patches import Patch
    from matplotlib.lines import Line2D
    return [*(Patch(color=MODE_COLORS[m], alpha=0.3, label=m) for m in MODES[1:]),
            Line2D([], [], color="tab:purple", lw=0.8, ls=":", label="new goal")]


def _traces(d, actual, desired, labels, unit, title, desired_label):
    fig = Figure(figsize=(8, 6.5))
    axes = fig.subplots(3, 1, sharex=True)
    for k, ax in enumerate(axes):
        _shade_modes(ax, d)
        ax.plot(d["t"], d[actual][:, k], color="k", lw=1.2, label=labels[k])
        ax.plot(d["t"], d[desired][:, k], color="tab:green", lw=1.0, ls="--", label=desired_label)
        ax.set_ylabel(f"{labels[k]} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(handles=ax.get_legend_handles_labels()[0] + _mode_legend(),
                  loc="upper left", fontsize=7, ncol=4)
    axes[-1].set_xlabel(d["t_label"])
    axes[0].set_title(title)
    fig.tight_layout()
    return fig


def _position(d):
    return _traces(d, "xi", "xi_d", ["x", "y", "z"], "m", "Position vs reference", "reference")


def _attitude(d):
    return _traces(d, "eta", "eta_d", ["psi", "theta", "phi"], "rad", "Attitude vs commanded eta_d",
                   "eta_d")


def _thrust(d):
    fig = Figure(figsize=(8, 3))
    ax = fig.subplots()
    _shade_modes(ax, d)
    ax.plot(d["t"], d["f"], color="k", lw=1.2)
    ax.set_xlabel(d["t_label"])
    ax.set_ylabel("f [N]")
    ax.set_title("Thrust")
    ax.grid(alpha=0.3)
    ax.legend(handles=_mode_legend(), loc="upper left", fontsize=7)
    fig.tight_layout()
    return fig


def _disturbance(d, records):
    """The estimate the planner used (control/disturbance.py): ground (x, y), air (x, y, z);
    frozen cycles marked."""
    est = [r.disturbance for r in records]
    ground = np.array([_vec(None if e is None else e.ground, n=2) for e in est])
    air = np.array([_vec(None if e is None else e.air) for e in est])
    frozen = np.array([e is not None and bool(e.frozen) for e in est])
    fig = Figure(figsize=(8, 5))
    axes = fig.subplots(2, 1, sharex=True)
    for ax, values, name in ((axes[0], ground, "ground"), (axes[1], air, "air")):
        _shade_modes(ax, d)
        for k in range(values.shape[1]):
            ax.plot(d["t"], values[:, k], lw=1.2, label=f"{name} {_AXES[k]}")
        ax.plot(d["t"][frozen], np.zeros(frozen.sum()), "|", color="grey", ms=4, label="frozen")
        ax.set_ylabel("[m/s^2]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, ncol=5)
    axes[0].set_title("Disturbance estimate (unmodelled acceleration, world frame)")
    axes[-1].set_xlabel(d["t_label"])
    fig.tight_layout()
    return fig


def _modes(d):
    fig = Figure(figsize=(8, 2))
    ax = fig.subplots()
    t = d["t"]
    for mode, a, b in _spans(d["mode"]):
        row = MODES.index(mode) if mode in MODES else 0
        ax.broken_barh([(t[a], max(t[min(b + 1, len(t) - 1)] - t[a], 1e-3))], (row - 0.4, 0.8),
                       color=MODE_COLORS.get(mode, "grey"))
    ax.set_yticks(range(len(MODES)), MODES)
    ax.set_ylim(-0.6, len(MODES) - 0.4)
    ax.set_xlim(t[0], t[-1] if t[-1] > t[0] else t[0] + 1)
    ax.set_xlabel(d["t_label"])
    ax.set_title("Mode (eq. 4)")
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return fig


def _battery(d, levels):
    fig = Figure(figsize=(8, 4.5))
    axes = fig.subplots(2, 1, sharex=True)
    volts, remaining = d["battery"][:, 0], 100.0 * d["battery"][:, 1]
    for ax, values, label in ((axes[0], volts, "pack [V]"), (axes[1], remaining, "remaining [%]")):
        _shade_modes(ax, d)
        ax.plot(d["t"], values, color="k", lw=1.2)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for (label, level), color in zip(levels.items(), ("tab:orange", "tab:red")):
        axes[1].axhline(100.0 * level, color=color, ls="--", lw=1.0, label=f"battery_{label}")
    axes[1].legend(handles=axes[1].get_legend_handles_labels()[0] + _mode_legend(),
                   loc="upper right", fontsize=7, ncol=4)
    axes[1].set_xlabel(d["t_label"])
    axes[0].set_title("Battery (as the vehicle reports it)")
    fig.tight_layout()
    return fig


def _path(d, obstacles, scenario, inflation, plane):
    i, j = plane
    fig = Figure(figsize=(8, 4.5))
    ax = fig.subplots()
    xi = d["xi"]
    for mode, a, b in _spans(d["mode"]):
        seg = xi[a:min(b + 2, len(xi)), :][:, [i, j]]
        ax.add_collection(LineCollection([seg], colors=MODE_COLORS.get(mode, "grey"), linewidths=2,
                                         zorder=3))
    for m in MODES:
        ax.plot([], [], color=MODE_COLORS[m], lw=2, label=m)
    ax.plot(d["xi_d"][:, i], d["xi_d"][:, j], color="tab:green", ls="--", lw=1, label="reference",
            zorder=2)
    if j == 2:
        ax.axhline(0.0, color="0.5", lw=0.8, zorder=1)  # z = 0: both wheels on the ground
    if scenario:
        for key, marker in (("start", "o"), ("goal", "*")):
            p = _get(scenario, key)
            if p is not None:
                ax.plot(p[i], p[j], marker=marker, color="k", ms=9, ls="", label=key, zorder=4)
    pts = np.vstack([xi[:, [i, j]], d["xi_d"][:, [i, j]]])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    lo, hi = (pts.min(0), pts.max(0)) if len(pts) else (np.zeros(2), np.ones(2))
    span = max(float(np.max(hi - lo)), 0.5)
    for ob in obstacles:
        for patch in _obstacle_patches(ob, plane, inflation, 10 * span, xi):
            ax.add_patch(patch)
    pad = 0.15 * span
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(min(lo[1] - pad, -0.05) if j == 2 else lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel(f"{_AXES[i]} [m]")
    ax.set_ylabel(f"{_AXES[j]} [m]")
    ax.set_title("Path, top view (x-y)" if j == 1 else "Path, side view (x-z)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    return fig


def _obstacle_patches(ob, plane, inflation, far, path=None):
    """An obstacle seen along the remaining axis: a cylinder a circle if its axis points that
    way, else a band (its outline projected on the plane; infinite cylinders run ``far`` each
    way); a sphere a circle; a box the outline of its corners projected (inflated: the box grown
    by the inflation, its rounded edges drawn square), filled only where the path passes beside
    it rather than above, below or in front of it (a room's side walls would hide the side view,
    a table top the drive under it)."""
    kind = _get(ob, "type", "cylinder") or "cylinder"
    if kind == "box":
        return _box_patches(ob, plane, inflation, path)
    i, j = plane
    c = np.asarray(_get(ob, "center"), dtype=float)
    if kind == "sphere":
        r = float(_get(ob, "radius"))
        out = [Circle((c[i], c[j]), r, color="0.35", alpha=0.9)]
        if inflation > 0:
            out.append(Circle((c[i], c[j]), r + inflation, fill=False, ls=":", ec="0.35"))
        return out
    a = np.asarray(_get(ob, "axis"), dtype=float)
    a = a / np.linalg.norm(a)
    r = float(_get(ob, "radius"))
    length = float(_get(ob, "length", 0.0) or 0.0)
    half = 0.5 * length if length > 0 else far
    out = []
    for rad, style in ((r, dict(color="0.35", alpha=0.9)),
                       (r + inflation, dict(fill=False, ls=":", ec="0.35"))):
        if rad <= r and style.get("fill") is False:
            continue
        a2 = np.array([a[i], a[j]])
        n = float(np.linalg.norm(a2))
        if n < 1e-6:  # the axis points out of the plane: a circle
            out.append(Circle((c[i], c[j]), rad, **style))
            continue
        u = a2 / n
        v = np.array([-u[1], u[0]])
        c2 = np.array([c[i], c[j]])
        e = u * half * n  # the projected half length
        w = v * rad
        corners = [c2 - e - w, c2 + e - w, c2 + e + w, c2 - e + w]
        out.append(Polygon(corners, closed=True, **style))
    return out


def _box_patches(ob, plane, inflation, path=None):
    i, j = plane
    z, x = box_axes(*(float(_get(ob, k, 0.0) or 0.0) for k in ("yaw", "pitch", "roll")))
    z, x = np.array(z), np.array(x)
    axes = np.stack([x, np.cross(z, x), z])   # rows: the box's local x, y, z
    c = np.asarray(_get(ob, "center"), dtype=float)
    half = 0.5 * np.asarray(_get(ob, "size"), dtype=float)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    grown = c + (signs * (half + inflation)) @ axes
    solid = dict(color="0.35", alpha=0.9) if _beside(grown, plane, path) else \
        dict(fill=False, ec="0.55", lw=0.8)
    out = []
    for grow, style in ((0.0, solid), (inflation, dict(fill=False, ls=":", ec="0.35"))):
        if grow <= 0 and style.get("fill") is False and style.get("ls") == ":":
            continue
        corners = c + (signs * (half + grow)) @ axes
        out.append(Polygon(_hull(corners[:, [i, j]]), closed=True, **style))
    return out


def _beside(corners, plane, path):
    """Whether the path, where it crosses the (inflated) box's shadow on the plane, meets it along
    the axis the view hides (no path: yes). Axis-aligned bounds of the corners."""
    if path is None or not len(path):
        return True
    i, j = plane
    k = 3 - i - j
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    p = path[np.all(np.isfinite(path), axis=1)]
    over = (p[:, i] >= lo[i]) & (p[:, i] <= hi[i]) & (p[:, j] >= lo[j]) & (p[:, j] <= hi[j])
    return bool(np.any((p[over, k] >= lo[k]) & (p[over, k] <= hi[k]))) or not over.any()


def _hull(pts):
    """The convex hull of 2-D points, counter-clockwise (Andrew's monotone chain)."""
    pts = sorted(map(tuple, np.round(pts, 12)))
    def half(seq):
        h = []
        for p in seq:
            while len(h) >= 2 and ((h[-1][0] - h[-2][0]) * (p[1] - h[-2][1])
                                   - (h[-1][1] - h[-2][1]) * (p[0] - h[-2][0])) <= 0:
                h.pop()
            h.append(p)
        return h
    lower, upper = half(pts), half(reversed(pts))
    return lower[:-1] + upper[:-1]
