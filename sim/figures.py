"""The paper's figures for any :class:`~sim.track.Track` (Figs. 7-12 in kind).

``obstacle_distance.png``: each vehicle's distance to each obstacle centre, radius drawn;
``trajectories.png``: 3-D paths with the obstacles drawn at their closest approach, plus a top
and a side view; ``separation.png``: every inter-vehicle distance with d_safe drawn.
Altitude is plotted as up (= -down) so the pictures read naturally. With more than
``LEGEND_MAX`` vehicles the figures name no vehicle and ``separation.png`` draws the smallest
inter-vehicle distance at each time instead of every pair (a 100-vehicle legend is unreadable).
"""

from __future__ import annotations

from itertools import combinations
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from mpl_toolkits.mplot3d import Axes3D  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection  # noqa: E402

from .closepairs import close_pairs  # noqa: E402
from .track import Track  # noqa: E402

__all__ = ["LEGEND_MAX", "plot_all", "plot_obstacle_distance", "plot_separation",
           "plot_trajectories"]

#: Vehicles up to which each is named in the legends and every pair is drawn.
LEGEND_MAX = 10


def plot_all(track: Track, out_dir: Path, title: str, d_safe_m: float) -> None:
    plot_obstacle_distance(track, out_dir / "obstacle_distance.png", title)
    plot_trajectories(track, out_dir / "trajectories.png", title)
    plot_separation(track, out_dir / "separation.png", title, d_safe_m)


def _label(vid: int) -> str:
    return f"UAV{vid + 1}"


def plot_obstacle_distance(track: Track, path: Path, title: str) -> None:
    n = max(len(track.obstacle_ids), 1)
    fig, axes = plt.subplots(n, 1, figsize=(8, 3.2 * n), squeeze=False)
    for o, oid in enumerate(track.obstacle_ids):
        ax = axes[o, 0]
        dist = np.linalg.norm(track.vehicle_ned_m - track.obstacle_ned_m[:, None, o, :], axis=-1)
        few = len(track.vehicle_ids) <= LEGEND_MAX
        for i, vid in enumerate(track.vehicle_ids):
            ax.plot(track.t_s, dist[:, i], label=_label(vid) if few else None, lw=1 if few else 0.5)
        ax.axhline(track.obstacle_radius_m[o], color="red", ls="--",
                   label=f"radius {track.obstacle_radius_m[o]:g} m")
        low = np.nanmin(dist)
        ax.set_ylim(0, max(4 * track.obstacle_radius_m[o], 3 * low))
        ax.set_ylabel(f"distance to {oid} centre [m]")
        ax.set_title(f"{title}: closest approach to {oid} {low:.1f} m")
        ax.legend(fontsize=7, ncol=3)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_trajectories(track: Track, path: Path, title: str) -> None:
    fig = plt.figure(figsize=(13, 5))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    top = fig.add_subplot(1, 3, 2)
    side = fig.add_subplot(1, 3, 3)
    veh = track.vehicle_ned_m
    few = len(track.vehicle_ids) <= LEGEND_MAX
    if not few:  # a crowd: one collection per view, not one artist per vehicle and view
        _crowd_paths(track, ax3, top, side)
    for i, vid in enumerate(track.vehicle_ids if few else ()):
        n_m, e_m, up_m = veh[:, i, 0], veh[:, i, 1], -veh[:, i, 2]
        (line,) = ax3.plot(e_m, n_m, up_m, lw=1 if few else 0.5)
        top.plot(e_m, n_m, color=line.get_color(), label=_label(vid) if few else None,
                 lw=1 if few else 0.5)
        side.plot(n_m, up_m, color=line.get_color())
        tgt = track.target_ned_m[i]
        top.plot(tgt[1], tgt[0], "x", color=line.get_color())
    for o, oid in enumerate(track.obstacle_ids):
        path_o = track.obstacle_ned_m[:, o, :]
        # Closest approach over the observed samples (rows where no vehicle was seen are NaN).
        closest = np.fmin.reduce(np.linalg.norm(veh - path_o[:, None, :], axis=-1), axis=1)
        k = 0 if np.isnan(closest).all() else int(np.nanargmin(closest))
        c, r = path_o[k], track.obstacle_radius_m[o]
        ax3.plot(path_o[:, 1], path_o[:, 0], -path_o[:, 2], "k--", lw=0.8)
        u, v = np.mgrid[0:2 * np.pi:24j, 0:np.pi:12j]
        ax3.plot_wireframe(c[1] + r * np.cos(u) * np.sin(v), c[0] + r * np.sin(u) * np.sin(v),
                           -c[2] + r * np.cos(v), color="gray", lw=0.4)
        top.plot(path_o[:, 1], path_o[:, 0], "k--", lw=0.8)
        top.add_patch(plt.Circle((c[1], c[0]), r, color="gray", alpha=0.4))
        top.annotate(f"{oid} @ {track.t_s[k]:.1f} s", (c[1], c[0]), fontsize=7)
        side.plot(path_o[:, 0], -path_o[:, 2], "k--", lw=0.8)
        side.add_patch(plt.Circle((c[0], -c[2]), r, color="gray", alpha=0.4))
    ax3.set_xlabel("east [m]")
    ax3.set_ylabel("north [m]")
    ax3.set_zlabel("up [m]")
    ax3.set_title(f"{title}: 3-D")
    top.set_xlabel("east [m]")
    top.set_ylabel("north [m]")
    top.set_title("top view, axes not to scale (obstacles at closest approach)", fontsize=9)
    if few:
        top.legend(fontsize=7)
    side.set_xlabel("north [m]")
    side.set_ylabel("up [m]")
    side.set_title("side view, axes not to scale", fontsize=9)
    for ax in (top, side):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: A crowd's paths are drawn from at most this many samples each.
_CROWD_POINTS = 200


def _crowd_paths(track: Track, ax3: Axes3D, top: plt.Axes, side: plt.Axes) -> None:
    """Every vehicle's path in the three views, coloured from the colour cycle, targets as
    crosses: as :func:`plot_trajectories` draws a few, in three collections, each path from
    at most ``_CROWD_POINTS`` of its samples (evenly spaced, and the last): at this size a
    path's finer detail is below a pixel, and a million 3-D vertices take minutes to draw."""
    stride = -(-len(track.t_s) // _CROWD_POINTS)  # at most _CROWD_POINTS points a path
    veh = np.concatenate([track.vehicle_ned_m[::stride], track.vehicle_ned_m[-1:]])
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    colour = [colours[i % len(colours)] for i in range(veh.shape[1])]
    paths = np.swapaxes(veh, 0, 1)  # (M, T, 3)
    e_n_up = np.stack([paths[..., 1], paths[..., 0], -paths[..., 2]], axis=-1)
    ax3.add_collection3d(Line3DCollection(e_n_up, colors=colour, linewidths=0.5))
    ax3.auto_scale_xyz(*(e_n_up[..., a][np.isfinite(e_n_up[..., a])] for a in range(3)))
    top.add_collection(LineCollection(e_n_up[..., [0, 1]], colors=colour, linewidths=0.5))
    side.add_collection(LineCollection(e_n_up[..., [1, 2]], colors=colour, linewidths=0.5))
    tgt = track.target_ned_m
    top.scatter(tgt[:, 1], tgt[:, 0], marker="x", c=colour, s=12, linewidths=0.8)
    for ax in (top, side):
        ax.autoscale_view()


def plot_separation(track: Track, path: Path, title: str, d_safe_m: float) -> None:
    fig, ax = plt.subplots(figsize=(8, 3.6))
    veh = track.vehicle_ned_m
    m = len(track.vehicle_ids)
    if m <= LEGEND_MAX:
        for i, j in combinations(range(m), 2):
            ax.plot(track.t_s, np.linalg.norm(veh[:, i] - veh[:, j], axis=-1), lw=1,
                    label=f"{_label(track.vehicle_ids[i])}-{_label(track.vehicle_ids[j])}")
    elif m > 1:
        ax.plot(track.t_s, [_smallest_distance(p) for p in veh], lw=1,
                label=f"smallest of {m * (m - 1) // 2} pairs")
    ax.axhline(d_safe_m, color="red", ls="--", label=f"d_safe {d_safe_m:g} m")
    ax.set_ylim(bottom=0)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("inter-UAV distance [m]")
    ax.set_title(f"{title}: distances inside the formation")
    ax.legend(fontsize=6, ncol=4)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


#: The smallest distance of a crowd is looked for among the pairs nearer than this first.
_NEAR_M = 10.0


def _smallest_distance(positions: np.ndarray) -> float:
    """Smallest distance between any two of (M, 3) positions (NaN rows: unobserved): among
    the pairs a grid finds nearer than ``_NEAR_M``, or twice that, ... until some pair is
    (:func:`sim.closepairs.close_pairs`); over every pair when none is within 10 km."""
    p = positions[~np.isnan(positions).any(axis=1)]
    if len(p) < 2:
        return float("nan")
    near_m = _NEAR_M
    while near_m < 1e4:  # the nearest pair is nearer than the first radius that finds a pair
        i, j = close_pairs(p, near_m)
        if len(i):
            return float(np.linalg.norm(p[i] - p[j], axis=1).min())
        near_m *= 2.0
    sq = np.einsum("ij,ij->i", p, p)
    d2 = sq[:, None] + sq[None, :] - 2.0 * p @ p.T
    np.fill_diagonal(d2, np.inf)
    return float(np.sqrt(max(d2.min(), 0.0)))
