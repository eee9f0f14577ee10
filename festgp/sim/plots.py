"""Plots of a closed-loop run: the lap over the track, speed, steering and lateral error."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_run(track, result, path: Path, title: str = "", line=None) -> Path:
    """Four panels saved as one PNG; returns the path. ``line``: the path the controller
    followed (a :class:`Track`, e.g. the MPC's racing line), drawn dashed over the track."""
    import matplotlib  # lazy: plotting only

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: plotting only

    fig = plt.figure(figsize=(13, 7.5))
    grid = fig.add_gridspec(3, 2, width_ratios=[1.25, 1])
    ax = fig.add_subplot(grid[:, 0])
    ax.plot(*track.left_boundary.T, color="tab:blue", lw=0.8)
    ax.plot(*track.right_boundary.T, color="gold", lw=0.8)
    for cones, colour in (
        (track.cones_left, "tab:blue"),
        (track.cones_right, "gold"),
        (track.cones_orange, "tab:orange"),
    ):
        if len(cones):
            ax.plot(*np.asarray(cones).T, "^", color=colour, ms=3)
    if line is not None:  # the path the controller followed, if not the centre line
        loop = np.vstack([line.centre, line.centre[:1]]) if line.closed else line.centre
        ax.plot(*loop.T, "--", color="0.4", lw=0.7, label=line.name)
        ax.legend(fontsize=7, loc="best")
    speed = np.hypot(result.body[:, 3], result.body[:, 4])
    sc = ax.scatter(result.body[:, 0], result.body[:, 1], c=speed, s=2, cmap="viridis")
    fig.colorbar(sc, ax=ax, label="speed (m/s)", shrink=0.7)
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    s = result.summary
    laps = ", ".join(f"{x:.2f}" for x in s["lap_times_s"]) or "none"
    ax.set_title(
        title
        or f"{s['controller']}: laps {laps} s; cones {s['cones_hit']}, "
        f"off track {s['track_limit_violations']}",
        fontsize=9,
    )
    t = result.t
    a1 = fig.add_subplot(grid[0, 1])
    a1.plot(t, speed)
    a1.set_ylabel("speed (m/s)")
    a2 = fig.add_subplot(grid[1, 1], sharex=a1)
    a2.plot(t, np.rad2deg(result.delta_cmd), label="commanded")
    a2.plot(t, np.rad2deg(result.delta_real), label="real (delay, bias)")
    a2.set_ylabel("steering (deg)")
    a2.legend(fontsize=7)
    a3 = fig.add_subplot(grid[2, 1], sharex=a1)
    a3.plot(t, result.e_lat)
    a3.set_ylabel("lateral error (m)")
    a3.set_xlabel("time (s)")
    for a in (a1, a2, a3):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_grip_map(track, grip, path: Path) -> Path:
    """The online adapter's grip map (:class:`festgp.mpc.grip.GripMap`): the track coloured by
    the friction factor, and the factor and the unexpected lateral-acceleration sigma along the
    arc length; returns the path."""
    import matplotlib  # lazy: plotting only

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: plotting only

    centres, factor, sigma = grip.centres_m, grip.factors, grip.sigma_mps2()
    fig, (ax, a1) = plt.subplots(1, 2, figsize=(13, 5), gridspec_kw={"width_ratios": [1, 1.3]})
    ax.plot(*track.left_boundary.T, color="0.6", lw=0.8)
    ax.plot(*track.right_boundary.T, color="0.6", lw=0.8)
    xy = np.asarray(track.interpolate(centres).xy).reshape(-1, 2)
    sc = ax.scatter(xy[:, 0], xy[:, 1], c=factor, s=25, cmap="RdYlGn", vmin=grip.config.min_factor,
                    vmax=1.0)  # fmt: skip
    fig.colorbar(sc, ax=ax, label="friction factor", shrink=0.7)
    ax.set_aspect("equal")
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    summary = grip.summary()
    ax.set_title(
        f"grip map: lowest {summary['min_factor']:.2f} at {summary['min_at_m']:.0f} m, "
        f"{summary['observed']} observations",
        fontsize=9,
    )
    a1.step(centres, factor, where="mid", color="tab:green", label="friction factor")
    a1.set_ylim(min(grip.config.min_factor, float(factor.min())) - 0.02, 1.02)
    a1.set_xlabel("arc length (m)")
    a1.set_ylabel("friction factor")
    a1.grid(alpha=0.3)
    a2 = a1.twinx()
    a2.step(centres, sigma, where="mid", color="tab:red", alpha=0.6, label="sigma")
    a2.set_ylabel("unexpected lateral-acceleration sigma (m/s^2)")
    lines = a1.get_lines() + a2.get_lines()
    a1.legend(lines, [ln.get_label() for ln in lines], fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
