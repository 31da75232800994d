"""Figures shared by the experiments and notebooks (matplotlib, SI units; degrees on axes).

Importing this module does not choose a matplotlib backend: matplotlib picks a non-interactive one
where there is no display, and ``MPLBACKEND=Agg`` forces it.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Sequence
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from planner.model.obstacles import Box, Capsule, Column, Sphere, Wall
from planner.model.shape import ConfigurationPolynomial, to_plane
from robots.arm import Arm

log = logging.getLogger(__name__)


def save(fig, path: Path, *, tight: bool = True) -> Path:
    """``fig`` as a 130 dpi PNG at ``path`` (folders made), then closed. ``tight``: crop to the drawn
    content (matplotlib draws the figure twice for it); a figure that lays itself out with
    ``subplots_adjust`` passes ``False`` and is drawn once."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, **({"bbox_inches": "tight"} if tight else {}))
    plt.close(fig)
    return path


def envelope(t: np.ndarray, y: np.ndarray, n_buckets: int) -> tuple[np.ndarray, np.ndarray]:
    """A decimated copy of the samples ``y`` (K, m) at times ``t`` (K,) that keeps every bucket's extremes.

    Up to ``2 n_buckets`` samples: in each of ``n_buckets`` runs of consecutive samples, the first and
    the last one by default, and for every column its minimum and maximum placed at those two times
    (in the order they occur), so a one-sample spike survives the decimation. Returns ``(t, y)``
    unchanged when there are fewer than ``2 n_buckets`` samples.
    """
    t = np.asarray(t)
    y = np.asarray(y)
    k = len(t)
    if k < 2 * n_buckets:
        return t, y
    edges = np.linspace(0, k, n_buckets + 1).astype(int)
    starts, size = edges[:-1], np.diff(edges)
    width = int(size.max())
    idx = np.minimum(starts[:, None] + np.arange(width)[None, :], (starts + size - 1)[:, None])  # (B, W)
    blocks = y[idx]  # (B, W, m)
    lo, hi = blocks.argmin(axis=1), blocks.argmax(axis=1)  # (B, m)
    first = np.minimum(lo, hi)
    second = np.maximum(lo, hi)
    rows = np.arange(len(starts))[:, None]
    cols = np.arange(y.shape[1])[None, :]
    out = np.empty((len(starts), 2, y.shape[1]))
    out[:, 0] = blocks[rows, first, cols]
    out[:, 1] = blocks[rows, second, cols]
    tt = np.stack([t[starts], t[starts + size - 1]], axis=1)
    return tt.reshape(-1), out.reshape(-1, y.shape[1])


def joint_profiles(s: np.ndarray, profiles: dict[str, np.ndarray], *, title: str = "",
                   regions: Sequence[tuple[float, float]] = (), xlabel: str = "base angle [deg]"):
    """Joint angles (deg) against the path parameter (rad, shown in deg); one line style per profile set."""
    nq = next(iter(profiles.values())).shape[1]
    fig, ax = plt.subplots(figsize=(8, 4.5))
    styles = ["-", "--", ":", "-."]
    colors = plt.cm.viridis(np.linspace(0, 0.9, nq))
    for k, (label, q) in enumerate(profiles.items()):
        for j in range(nq):
            ax.plot(np.rad2deg(s), np.rad2deg(q[:, j]), styles[k % 4], color=colors[j], lw=1.5,
                    label=f"{'base' if j == 0 else f'joint {j}'} ({label})")
    for lo, hi in regions:
        ax.axvspan(np.rad2deg(lo), np.rad2deg(hi), color="0.9", zorder=0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("joint angle [deg]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="best")
    return fig


def arm_views(arm: Arm, configurations: Sequence[np.ndarray], *, path_points: np.ndarray | None = None,
              coefficients: Sequence[np.ndarray] | None = None, obstacles: Sequence = (),
              critical_points: np.ndarray | None = None, title: str = ""):
    """Top view (x-y) and side view (in-plane X-Z) of the arm at several configurations."""
    fig, (top, side) = plt.subplots(1, 2, figsize=(11, 4.8))
    colors = plt.cm.plasma(np.linspace(0, 0.85, max(len(configurations), 1)))
    if path_points is not None:
        top.plot(path_points[:, 0], path_points[:, 1], "k:", lw=1, label="task path")
    for ob in obstacles:
        draw_top(ob, top)
    for i, q in enumerate(configurations):
        pts = arm.chain_points(q)
        top.plot(pts[:, 0], pts[:, 1], "o-", color=colors[i], ms=3)
        xz = to_plane(pts, q[0], arm.shoulder_height)
        for ob in obstacles:  # the obstacle's cross-section where this arm plane cuts it
            draw_side(ob, side, q[0], arm.shoulder_height)
        side.plot(xz[:, 0], xz[:, 1] + arm.shoulder_height, "o-", color=colors[i], ms=3,
                  label=f"base {np.rad2deg(q[0]):.0f} deg")
        if coefficients is not None and np.all(np.isfinite(coefficients[i])) and np.isfinite(xz[-1, 0]):
            X = np.linspace(0, xz[-1, 0], 100)
            side.plot(X, ConfigurationPolynomial(coefficients[i])(X) + arm.shoulder_height, "--",
                      color=colors[i], lw=0.8)
    if critical_points is not None and len(critical_points):
        cp = np.asarray(critical_points)
        top.plot(cp[:, 0], cp[:, 1], "rx", ms=7, label="critical points")
    top.plot(0, 0, "ks", ms=8)
    side.plot([0, 0], [0, arm.shoulder_height], "k-", lw=4)
    for ax, (xlabel, ylabel, name) in ((top, ("x [m]", "y [m]", "top view")),
                                       (side, ("in-plane X [m]", "z [m]",
                                               "side view (arm plane; dashed: configuration polynomial)"))):
        ax.set_aspect("equal")
        ax.set(xlabel=xlabel, ylabel=ylabel, title=name)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(title)
    return fig


#: colours of the controller's statuses in the closed-loop figures (moving and done unshaded)
CONTROL_SHADES = {"avoiding": "tab:blue", "freezing": "tab:orange", "frozen": "tab:red", "resuming": "tab:green"}


def shade_statuses(ax, t: np.ndarray, status: Sequence[str]) -> None:
    """Shade the time spans (s) of every status of :data:`CONTROL_SHADES` on ``ax``."""
    st = np.asarray(status)
    for name, color in CONTROL_SHADES.items():
        on = np.concatenate([[0], (st == name).astype(int), [0]])
        edges = np.flatnonzero(np.diff(on))
        for a, b in zip(edges[::2], edges[1::2]):
            ax.axvspan(t[a], t[min(b, len(t) - 1)], color=color, alpha=0.15, lw=0)


def closed_loop(run, *, title: str = ""):
    """A closed-loop run: true and sensed clearance (cm) and the joint angles (rad) against time (s), the
    controller's statuses shaded (blue avoiding, orange freezing, red frozen, green resuming)."""
    fig, (a, b) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    a.plot(run.t, 100 * np.asarray(run.true_clearance), label="true clearance (scorer)", color="k")
    sensed = np.where(np.isfinite(run.sensed_clearance), run.sensed_clearance, np.nan)
    a.plot(run.t, 100 * sensed, label="clearance to the sensed model", color="tab:purple", lw=0.8)
    a.axhline(0, color="k", lw=0.6)
    a.set_ylabel("clearance [cm]")
    a.set_ylim(-10, 40)
    a.legend(fontsize=8)
    for j in range(run.q.shape[1]):
        b.plot(run.t, run.q[:, j], lw=1.0, label="base" if j == 0 else f"joint {j}")
    b.set_ylabel("joint angle [rad]")
    b.set_xlabel("t [s]")
    b.legend(ncol=6, fontsize=7)
    for ax in (a, b):
        shade_statuses(ax, run.t, run.status)
    a.set_title(title or "closed loop (shaded: blue avoiding, orange freezing, red frozen, green resuming)")
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- obstacles
# One drawing per obstacle class, registered here (the obstacle classes hold no drawing code). A new shape
# registers its own with ``@draw_top.register`` / ``@draw_side.register``; without one, the top view draws
# its bounding capsule (:meth:`planner.model.obstacles.Obstacle.capsule`) and the side view nothing.
@functools.singledispatch
def draw_top(obstacle, ax) -> None:
    """Draw ``obstacle`` in a top view (x-y, m) on ``ax``: its registered drawing, else the outline of its
    bounding capsule's projection (nothing for an unbounded obstacle with no drawing of its own)."""
    try:
        A, B, r = obstacle.capsule()
    except (AttributeError, NotImplementedError):
        log.debug("draw_top: %r has neither a drawing nor a bounding capsule; not drawn", obstacle)
        return
    a, b, r = np.asarray(A, float)[:2], np.asarray(B, float)[:2], float(r)
    d = b - a
    n = float(np.hypot(*d))
    if n < 1e-12:
        ax.add_patch(plt.Circle(tuple(a), r, color="k", alpha=0.8))
        return
    # the projection of a capsule is the stadium of the projected segment and the same radius
    phi = np.arctan2(d[1], d[0]) + np.linspace(np.pi / 2, 3 * np.pi / 2, 24)
    arc = np.stack([np.cos(phi), np.sin(phi)], axis=1) * r
    ax.add_patch(plt.Polygon(np.vstack([a + arc, b - arc]), closed=True, color="k", alpha=0.8))


@functools.singledispatch
def draw_side(obstacle, ax, q0: float, shoulder_height: float) -> None:
    """Draw the cross-section of ``obstacle`` with the arm plane of base angle ``q0`` (rad) on the side view
    ``ax`` (in-plane X, z; m): its registered drawing, else nothing."""


@draw_top.register
def _(ob: Sphere, ax) -> None:
    ax.add_patch(plt.Circle(ob.center[:2], ob.radius, color="k", alpha=0.8))


@draw_side.register
def _(ob: Sphere, ax, q0: float, shoulder_height: float) -> None:
    c = np.asarray(ob.center, float)
    off = -np.sin(q0) * c[0] + np.cos(q0) * c[1]
    if abs(off) < ob.radius:
        r = np.sqrt(ob.radius**2 - off**2)
        X = np.cos(q0) * c[0] + np.sin(q0) * c[1]
        ax.add_patch(plt.Circle((X, c[2]), r, color="k", alpha=0.6))


@draw_top.register
def _(ob: Column, ax) -> None:
    ax.add_patch(plt.Circle((ob.x, ob.y), ob.radius, color="k", alpha=0.85))


@draw_side.register
def _(ob: Column, ax, q0: float, shoulder_height: float) -> None:
    off = -np.sin(q0) * ob.x + np.cos(q0) * ob.y
    if abs(off) < ob.radius:  # the arm plane cuts the column
        w = np.sqrt(ob.radius**2 - off**2)
        X = np.cos(q0) * ob.x + np.sin(q0) * ob.y
        ax.add_patch(plt.Rectangle((X - w, ob.bottom_z), 2 * w, ob.top_z - ob.bottom_z, color="k", alpha=0.6))


@draw_top.register
def _(ob: Box, ax) -> None:
    c, h = np.asarray(ob.center), np.asarray(ob.half_extents)
    ax.add_patch(plt.Rectangle(c[:2] - h[:2], 2 * h[0], 2 * h[1], color="k", alpha=0.7))


@draw_top.register
def _(ob: Capsule, ax) -> None:
    a, b = np.asarray(ob.a, float), np.asarray(ob.b, float)
    ax.plot([a[0], b[0]], [a[1], b[1]], "k-", lw=max(1.0, 200 * ob.radius), alpha=0.8, solid_capstyle="round")


@draw_top.register
def _(ob: Wall, ax) -> None:
    p, n = np.asarray(ob.point, float), np.asarray(ob.normal, float)
    t = np.array([-n[1], n[0]]) / max(np.hypot(n[0], n[1]), 1e-12)
    seg = np.array([p[:2] - 2 * t, p[:2] + 2 * t])
    ax.plot(seg[:, 0], seg[:, 1], "k-", lw=3)
