"""Figures: rollouts on a shaded sphere (the paper's Fig. 1) and tracking error vs time.

Rendering uses matplotlib's object API (no pyplot, no display needed). The sphere is drawn in
an orthographic view computed here, so points behind the sphere are really hidden (faded),
which matplotlib's 3D axes do not do.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import NullFormatter


def _save(fig: Figure, path: str | Path, title: str | None, *, bottom: float = 0.0) -> Path:
    """Title (wrapped), lay out above ``bottom`` (figure fraction kept for a figure legend), save."""
    if title:
        # wrapped to the figure's width (about 11 characters an inch at 11 pt), never clipped
        fig.suptitle(textwrap.fill(title, width=max(40, int(11 * fig.get_figwidth()))), fontsize=11)
    fig.tight_layout(rect=(0, bottom, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def position_axes_3d(ax, title: str, *, legend: bool = True) -> None:
    """Finish a 3D axes of positions: ``x, y, z`` labelled in metres, ``title``, and the legend of
    its labelled artists (upper left) unless ``legend=False``."""
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title, fontsize=10)
    if legend:
        ax.legend(loc="upper left", fontsize=8)


def _view_basis(view: Sequence[float]) -> np.ndarray:
    """Rows (right, up, toward-viewer) of an orthonormal view frame looking along ``-view``."""
    v = np.asarray(view, dtype=float)
    v = v / np.linalg.norm(v)
    up_hint = np.array([0.0, 0.0, 1.0]) if abs(v[2]) < 0.95 else np.array([0.0, 1.0, 0.0])
    r = np.cross(up_hint, v)
    r /= np.linalg.norm(r)
    return np.stack([r, np.cross(v, r), v])


def _shaded_disk(ax, basis: np.ndarray, light: np.ndarray, res: int = 400) -> None:
    x = np.linspace(-1, 1, res)
    X, Y = np.meshgrid(x, x)
    inside = X**2 + Y**2 <= 1.0
    Z = np.sqrt(np.clip(1.0 - X**2 - Y**2, 0.0, None))
    normals = X[..., None] * basis[0] + Y[..., None] * basis[1] + Z[..., None] * basis[2]
    shade = 0.35 + 0.65 * np.clip(normals @ light, 0.0, None)
    img = np.ones((res, res, 4))
    img[..., :3] = shade[..., None] * np.array([0.62, 0.74, 0.90])
    img[..., 3] = inside
    ax.imshow(img, extent=(-1, 1, -1, 1), origin="lower", interpolation="bilinear", zorder=0)
    t = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(t), np.sin(t), color="0.35", lw=0.8, zorder=1)


def _project(points: np.ndarray, basis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = points @ basis.T
    return p[..., :2], p[..., 2] >= 0.0


def _draw_panel(ax, q, qd, t, k, ref_curve, basis, light, tail, dot: float = 3.0) -> None:
    """One orthographic frame: shaded sphere, reference curve, rollouts at sample ``k`` with tails."""
    _shaded_disk(ax, basis, light)
    rc, rfront = _project(ref_curve, basis)
    seg = np.stack([rc[:-1], rc[1:]], axis=1)
    front = rfront[:-1] & rfront[1:]
    ax.add_collection(LineCollection(seg[front], colors="k", linewidths=1.2, zorder=2))
    ax.add_collection(LineCollection(seg[~front], colors="k", linewidths=0.6, alpha=0.25, linestyles="--", zorder=2))
    lo = max(0, k - tail)
    tails, tfront = _project(q[lo : k + 1], basis)
    if k > lo:
        segs = np.stack([tails[:-1], tails[1:]], axis=2).reshape(-1, 2, 2)
        vis = (tfront[:-1] & tfront[1:]).reshape(-1)
        ax.add_collection(LineCollection(segs[vis], colors="tab:orange", linewidths=0.5, alpha=0.35, zorder=3))
    pos, front_pts = tails[-1], tfront[-1]
    ax.scatter(*pos[front_pts].T, s=dot, color="tab:red", zorder=4, linewidths=0)
    ax.scatter(*pos[~front_pts].T, s=0.7 * dot, color="tab:red", alpha=0.15, zorder=3, linewidths=0)
    ref_pt, ref_front = _project(qd[k], basis)
    ax.scatter(*ref_pt, s=120, marker="*", color="gold", edgecolors="k", linewidths=0.8,
               alpha=1.0 if ref_front else 0.4, zorder=5)
    ax.set_title(f"t = {t[k]:.2f} s", fontsize=10)
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(-1.05, 1.05)
    ax.set_aspect("equal")
    ax.axis("off")


def _view_and_light(view: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    basis = _view_basis(view)
    light = np.array([-0.4, 0.6, 0.7]) @ basis  # upper left, in front of the viewer
    return basis, light / np.linalg.norm(light)


def _s2_arrays(rollout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q, qd, t = np.asarray(rollout.q), np.asarray(rollout.q_d), np.asarray(rollout.t)
    if q.shape[-1] != 3:
        raise ValueError(f"sphere figures draw S^2 only; the rollout lives in R^{q.shape[-1]}")
    return q, qd, t


def sphere_snapshots(
    rollout,
    path: str | Path,
    *,
    reference_path: np.ndarray | None = None,
    fractions: Sequence[float] = (0.0, 0.05, 0.15, 1.0),
    tail: int = 12,
    view: Sequence[float] = (1.0, -0.6, 0.55),
    title: str | None = None,
) -> Path:
    """Snapshots of all rollouts on S^2 (like the paper's Fig. 1) at the given fractions of the
    horizon (by default early frames, where the motion is, and the converged end).

    ``rollout`` has ``q (T, N, 3)``, ``q_d (T, 3)`` and ``t (T,)`` (a
    :class:`~homtrack.sphere.SphereRollout`, or a satellite rollout, whose ``q`` is the bearing). Each panel shows the shaded sphere, the
    reference curve (``reference_path``, ``(K, 3)``; by default the reference samples), the
    current reference point (star) and every rollout's current position with a tail of its
    ``tail`` previous samples. Points on the far side are drawn faded. Returns the PNG path.
    """
    q, qd, t = _s2_arrays(rollout)
    basis, light = _view_and_light(view)
    ref_curve = qd if reference_path is None else np.asarray(reference_path)
    idx = np.unique(np.round(np.asarray(fractions) * (q.shape[0] - 1)).astype(int))
    fig = Figure(figsize=(3.2 * len(idx), 3.9), dpi=150)
    for j, k in enumerate(idx):
        _draw_panel(fig.add_subplot(1, len(idx), j + 1), q, qd, t, k, ref_curve, basis, light, tail)
    fig.legend(handles=_legend_handles(), loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.subplots_adjust(bottom=0.1)
    return _save(fig, path, title)


def _legend_handles():
    from matplotlib.lines import Line2D

    return [
        Line2D([], [], color="k", lw=1.2, label="reference curve (dashed: far side)"),
        Line2D([], [], marker="*", color="gold", markeredgecolor="k", ls="", markersize=11, label="reference now"),
        Line2D([], [], marker="o", color="tab:red", ls="", markersize=3, label="rollouts now"),
        Line2D([], [], color="tab:orange", lw=1.0, alpha=0.6, label="recent path"),
    ]


def sphere_animation(
    rollout,
    path: str | Path,
    *,
    reference_path: np.ndarray | None = None,
    frames: int = 80,
    fps: int = 15,
    t_max: float | None = None,
    tail: int = 6,
    view: Sequence[float] = (1.0, -0.6, 0.55),
    title: str | None = None,
) -> Path:
    """An animated GIF of all rollouts moving on the shaded sphere (like the paper's Fig. 1).

    ``frames`` frames evenly spaced over the saved samples up to time ``t_max`` (default: all),
    at ``fps`` frames per second. Returns the GIF path.
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    q, qd, t = _s2_arrays(rollout)
    basis, light = _view_and_light(view)
    ref_curve = qd if reference_path is None else np.asarray(reference_path)
    last = q.shape[0] - 1 if t_max is None else int(np.searchsorted(t, t_max))
    idx = np.unique(np.round(np.linspace(0, min(last, q.shape[0] - 1), frames)).astype(int))
    qs, qds, ts = q[idx], qd[idx], t[idx]
    # 600 x 640 pixels, dots large enough to see at that size.
    fig = Figure(figsize=(6.0, 6.4), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    fig.legend(handles=_legend_handles(), loc="lower center", ncol=2, fontsize=8, frameon=False)

    def draw(j):
        ax.clear()
        _draw_panel(ax, qs, qds, ts, j, ref_curve, basis, light, tail, dot=14.0)
        if title:
            ax.set_title(f"{title}\nt = {ts[j]:.1f} s", fontsize=9)
        return []

    anim = FuncAnimation(fig, draw, frames=len(idx), blit=False)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    anim.save(path, writer=PillowWriter(fps=fps))
    return path


def error_panels(
    t: np.ndarray,
    panels: Sequence[tuple[np.ndarray, str]],
    path: str | Path,
    *,
    tol: float = 1e-6,
    title: str | None = None,
) -> Path:
    """Log-scale error curves of every rollout, one panel per ``(E (T, N), ylabel)``, with the
    median and the maximum over rollouts highlighted and the tolerance drawn. Returns the PNG path."""
    t = np.asarray(t)
    floor = 1e-16
    fig = Figure(figsize=(5.0 * len(panels), 3.8), dpi=150)
    for j, (E, label) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), j + 1)
        E = np.maximum(np.asarray(E), floor)
        lines = np.stack([np.broadcast_to(t[:, None], E.shape), E], axis=-1).transpose(1, 0, 2)
        alpha = float(np.clip(8.0 / E.shape[1], 0.05, 0.4))
        ax.add_collection(LineCollection(lines, colors="tab:blue", linewidths=0.3, alpha=alpha))
        ax.semilogy(t, np.median(E, axis=1), color="k", lw=1.5, label="median")
        ax.semilogy(t, E.max(axis=1), color="tab:red", lw=1.0, label="max over rollouts")
        ax.axhline(tol, color="0.3", ls=":", lw=1.0, label=f"tolerance {tol:g}")
        ax.set_xlim(t[0], t[-1])
        ax.set_ylim(max(floor, E.min() * 0.5), E.max() * 2)
        ax.set_xlabel("t (s)")
        ax.set_ylabel(label)
        ax.grid(True, which="major", alpha=0.3)
        if j == 0:
            ax.legend(loc="upper right", fontsize=8)
    return _save(fig, path, title)


def error_vs_time(rollout, path: str | Path, *, tol: float = 1e-6, title: str | None = None,
                  labels: tuple[str, str] = (r"$|q - q_d|$", r"$|\dot q - \dot q_d|$ (rad/s)")) -> Path:
    """:func:`error_panels` of ``rollout.position_error`` and ``rollout.velocity_error`` (a sphere
    rollout; for the satellite pass the bearing's ``labels``)."""
    panels = [
        (np.asarray(rollout.position_error), labels[0]),
        (np.asarray(rollout.velocity_error), labels[1]),
    ]
    return error_panels(np.asarray(rollout.t), panels, path, tol=tol, title=title)


def effort(t: np.ndarray, F: np.ndarray, path: str | Path, *, unit: str = "N", title: str | None = None) -> Path:
    """Control effort ``|f|`` of every rollout over time, ``F (T, N)``, with the median and the
    maximum over rollouts (linear scale: the effort settles to the feedforward, not to zero)."""
    t, F = np.asarray(t), np.asarray(F)
    fig = Figure(figsize=(6.0, 3.6), dpi=150)
    ax = fig.add_subplot(1, 1, 1)
    lines = np.stack([np.broadcast_to(t[:, None], F.shape), F], axis=-1).transpose(1, 0, 2)
    ax.add_collection(LineCollection(lines, colors="tab:blue", linewidths=0.3, alpha=float(np.clip(8.0 / F.shape[1], 0.05, 0.4))))
    ax.plot(t, np.median(F, axis=1), color="k", lw=1.5, label="median")
    ax.plot(t, F.max(axis=1), color="tab:red", lw=1.0, label="max over rollouts")
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(0.0, 1.05 * float(F.max()) if F.size and F.max() > 0 else 1.0)
    ax.set_xlabel("t (s)")
    ax.set_ylabel(f"$|f|$ ({unit})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path, title)


_OUTCOME_COLORS = {"converged": "#2a9d4a", "not_converged": "#e9a23b", "diverged": "#d62828", "nan": "#111111"}


def verify_figures(result: dict, raw: dict, outdir: str | Path) -> dict[str, str]:
    """Figures of a :func:`homtrack.study.study`: outcome fractions per controller and speed,
    convergence-time histograms, and (on S^2) where on the sphere the failures start."""
    outdir = Path(outdir)
    system, speeds, ctrls = result["system"], result["speeds"], result["controllers"]
    stem = system.replace(":", "_")  # general:<problem>: no colon in a file name (a URL scheme)
    figs = {}

    # 1. Outcomes per cell; failure fractions are tiny, so the axis is the fraction *not* converged.
    fig = Figure(figsize=(7.0, 0.45 * len(ctrls) * len(speeds) + 1.4))
    ax = fig.add_subplot(1, 1, 1)
    labels, y = [], 0
    for c in ctrls:
        for s in speeds:
            cell = result["cells"][f"{c}@{s:g}"]
            left = 0.0
            for name in result["outcomes"][1:]:
                frac = cell["counts"][name] / cell["n"]
                ax.barh(y, frac, left=left, color=_OUTCOME_COLORS[name], label=name if y == 0 else None)
                left += frac
            lo, hi = cell["ci95"]
            ax.errorbar(1 - cell["fraction_converged"], y, xerr=[[max(0.0, hi - cell["fraction_converged"])],
                        [max(0.0, cell["fraction_converged"] - lo)]], fmt="none", ecolor="0.3", capsize=3)
            ax.text(max(left, 0) + 0.005, y, f"{100 * (1 - cell['fraction_converged']):.2f}% failed", va="center", fontsize=7)
            labels.append(f"{c}, speed {s:g}")
            y += 1
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel(f"fraction of {result['num']} states not converged (whisker: 95% CI)")
    ax.set_xlim(0, max(0.05, 1.25 * max(1 - cl["fraction_converged"] for cl in result["cells"].values())))
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3)
    figs["outcomes"] = str(_save(fig, outdir / f"verify_{stem}_outcomes.png", f"{system}: outcomes by controller and speed"))

    # 2. Convergence times of the converged states, at every speed.
    fig = Figure(figsize=(3.6 * len(speeds), 3.0))
    for i, s in enumerate(speeds):
        ax = fig.add_subplot(1, len(speeds), i + 1)
        for c in ctrls:
            _, metrics, outcome = raw[f"{c}@{s:g}"]
            t = metrics["time_to_converge"][outcome == 0]
            if t.size:
                ax.hist(t, bins=60, histtype="step", label=c)
        ax.set_xlabel(f"time to stay below tol (s), speed {s:g}")
        ax.set_ylabel("states")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
        else:  # a held or disturbed loop converges nowhere: the practical table says how it settles
            ax.text(0.5, 0.5, "no state converged to tol", ha="center", va="center", transform=ax.transAxes)
    figs["convergence_times"] = str(_save(fig, outdir / f"verify_{stem}_times.png", f"{system}: convergence times"))

    # 3. Where the system records how far each flight strayed (the quadrotor): the fraction of
    # states that strayed beyond d, against d, so medians and tails read off one curve.
    first = raw[f"{ctrls[0]}@{speeds[0]:g}"][1]
    if "max_position_error" in first:
        fig = Figure(figsize=(3.6 * len(speeds), 3.2))
        for i, s in enumerate(speeds):
            ax = fig.add_subplot(1, len(speeds), i + 1)
            for c in ctrls:
                d = np.sort(raw[f"{c}@{s:g}"][1]["max_position_error"])
                d = d[np.isfinite(d)]
                ax.loglog(d, 1.0 - np.arange(d.size) / d.size, label=c)
            ax.axhline(0.5, color="0.6", lw=0.8, ls=":")
            ax.axhline(0.05, color="0.6", lw=0.8, ls="--")
            ax.set_xlabel(f"largest position error d (m), speed {s:g}")
            ax.set_ylabel("fraction of states beyond d")
            ax.grid(True, which="both", alpha=0.25)
            ax.legend(fontsize=7)
        active = ", ".join(f"{k.replace('_', ' ')} {v:g}" for k, v in result.get("perturbations", {}).items()
                           if v and not isinstance(v, bool))
        figs["excursion"] = str(_save(fig, outdir / f"verify_{stem}_excursion.png",
                                      f"{system}{f' ({active})' if active else ''}: how far each flight strayed, "
                                      f"{result['num']} states (dotted: median, dashed: p95)"))

    # 4. On S^2: initial configurations of the failures, front and back hemispheres.
    if system == "sphere":
        s = speeds[-1]
        basis_f, light = _view_and_light((1.0, -0.6, 0.5))
        views = [basis_f, basis_f * np.array([[-1.0], [1.0], [-1.0]])]  # the far side, seen from behind
        fig = Figure(figsize=(2.6 * len(ctrls), 5.2))
        for j, c in enumerate(ctrls):
            state, _, outcome = raw[f"{c}@{s:g}"]
            q0 = np.asarray(state[0])
            for r, basis in enumerate(views):
                ax = fig.add_subplot(2, len(ctrls), r * len(ctrls) + j + 1)
                _shaded_disk(ax, basis, light @ basis_f.T @ basis if r else light, res=200)
                xy, front = _project(q0, basis)
                # One uniform subsample of all states with equal dots, so each colour's area is its
                # share; a rare outcome (< 2% of the states) is then overdrawn in full, larger.
                vis = np.flatnonzero(front)
                sub = vis[np.random.default_rng(0).permutation(vis.size)[:6000]]
                colors = np.array([_OUTCOME_COLORS[name] for name in result["outcomes"]])[outcome[sub]]
                ax.scatter(xy[sub, 0], xy[sub, 1], s=1.0, c=colors, linewidths=0)
                for name in result["outcomes"][1:]:
                    m = np.flatnonzero(front & (outcome == result["outcomes"].index(name)))
                    if 0 < m.size < 0.02 * outcome.size:
                        ax.scatter(xy[m, 0], xy[m, 1], s=6, color=_OUTCOME_COLORS[name], linewidths=0)
                ax.set_aspect("equal")
                ax.axis("off")
                if r == 0:
                    ax.set_title(f"{c}\n{int((outcome != 0).sum())} failed", fontsize=8)
        fig.legend(handles=[Line2D([], [], ls="", marker="o", color=_OUTCOME_COLORS[name], label={"nan": "NaN"}.get(name, name.replace("_", " ")))
                            for name in result["outcomes"]], loc="lower center", ncol=len(result["outcomes"]),
                   fontsize=8, frameon=False)
        figs["basins"] = str(_save(fig, outdir / f"verify_{stem}_basins.png",
                                   f"S^2, speed {s:g}: initial positions by outcome (top row: front, bottom row: "
                                   "back; dot areas in proportion, outcomes under 2% enlarged)", bottom=0.05))
    return figs


def sweep_figure(result: dict, path: str | Path) -> Path:
    """Left: the ultimate bound (max over states solid, median dashed) of every controller against
    the swept perturbation, log-log, with the fitted order of the max in the legend. Right: the
    fraction that settles within the practical bound (what a saturation level decides). The swept
    values are the ticks; coinciding controllers stay visible (each drawn with a smaller marker
    than the one before); one legend below both panels."""
    values = np.asarray(result["values"], dtype=float)
    name = result["parameter"]
    unit = {"control_rate": "control rate (Hz)", "delay": "delay (s)", "mismatch": "mass/inertia mismatch fraction",
            "saturation": "saturation level (N, N m)", "noise": "measurement noise std", "disturbance": "disturbance size"}
    cells = list(result["ultimate_error"])
    fig = Figure(figsize=(10.0, 4.6), dpi=150)
    ax, bx = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    handles = []
    for i, cell in enumerate(cells):
        u = result["ultimate_error"][cell]
        color, marker, size = f"C{i}", "osD^v<>p"[i % 8], 9.0 - 6.0 * i / max(1, len(cells) - 1)
        med = np.array([x["median"] for x in u])
        worst = np.array([x["max"] for x in u])
        ax.plot(values, worst, "-", marker=marker, ms=size, color=color, zorder=2 + i)
        ax.plot(values, med, "--", marker=marker, ms=size * 0.7, color=color, alpha=0.7, lw=1.0, zorder=2 + i)
        bx.plot(values, 100 * np.asarray(result["fraction_settled"][cell]), "-", marker=marker, ms=size,
                color=color, zorder=2 + i)
        order = result["order"][cell]
        label = cell + (f" (order of max {order:.2f})" if np.isfinite(order) else "")
        handles.append(Line2D([], [], color=color, marker=marker, ms=7, label=label))
    handles += [Line2D([], [], color="0.3", ls="-", label="max over states"),
                Line2D([], [], color="0.3", ls="--", label="median")]
    for a in (ax, bx):
        a.set_xlabel(unit.get(name, name))
        a.grid(True, which="major", alpha=0.3)
        if (values > 0).all() and name != "saturation":
            a.set_xscale("log")
        a.set_xticks(values, [f"{v:g}" for v in values])
        a.xaxis.set_minor_formatter(NullFormatter())
    ax.set_yscale("log")
    ax.set_ylabel("ultimate error (last 10% of the horizon)")
    bx.set_ylabel("settled within the practical bound (%)")
    bx.set_ylim(-3, 103)
    fig.legend(handles=handles, loc="lower center", ncol=min(3, len(handles)), fontsize=9, frameon=False)
    return _save(fig, path, f"{result['system']}: ultimate bound and settled fraction against {name.replace('_', ' ')}",
                 bottom=0.06 + 0.045 * ((len(handles) + 2) // 3))


def gain_sweep_figure(result: dict, path: str | Path) -> Path:
    """Heatmaps over the ``kp`` x ``kd`` grid of :func:`homtrack.study.grid.sweep_gains`: per
    cell (controller @ speed, one column each), the judged fraction (converged, or settled under
    perturbations; top) and the median time to converge (bottom), the value written in each
    square."""
    cells = list(result["cells"])
    kp, kd = result["kp"], result["kd"]
    what = "settled" if result["measure"] == "fraction_settled" else "converged"
    fig = Figure(figsize=(max(3.2 * len(cells), 4.0), 6.4), dpi=130)
    for j, key in enumerate(cells):
        cell = result["cells"][key]
        for r, (field, label, cmap, vmin, vmax) in enumerate((
                (result["measure"], f"% {what}", "RdYlGn", 0.0, 100.0),
                ("median_time_to_converge", "median t_conv (s)", "viridis_r", None, None))):
            ax = fig.add_subplot(2, len(cells), r * len(cells) + j + 1)
            z = np.asarray(cell[field], dtype=float) * (100.0 if r == 0 else 1.0)
            im = ax.imshow(np.ma.masked_invalid(z), origin="lower", cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
            for a in range(len(kp)):
                for b in range(len(kd)):
                    text = "-" if not np.isfinite(z[a, b]) else (f"{z[a, b]:.0f}" if r == 0 else f"{z[a, b]:.2g}")
                    ax.text(b, a, text, ha="center", va="center", fontsize=7)
            ax.set_xticks(range(len(kd)), [f"{v:g}" for v in kd], fontsize=7)
            ax.set_yticks(range(len(kp)), [f"{v:g}" for v in kp], fontsize=7)
            ax.set_xlabel("kd", fontsize=8)
            ax.set_ylabel("kp", fontsize=8)
            ax.set_title(f"{key}: {label}", fontsize=8)
            fig.colorbar(im, ax=ax, shrink=0.8)
    return _save(fig, path, f"{result['system']}: gain sweep ({result['num']} states per point; kp, kd are "
                 f"{result['gain_meaning']})")
