"""Figures like the paper's; every function returns ``(fig, axes)`` and never shows them.

Inputs are ``{label: SimResult}`` mappings (ordered); angles in rad, torques in N·m, time in s.
"""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from uw_manipulator.fuzzy import SET_NAMES, FuzzyEngine  # noqa: E402

JOINTS = ("joint 1", "joint 2")


def _grid(n_rows: int, title: str, height: float = 2.6):
    fig, axes = plt.subplots(n_rows, 2, figsize=(11, height * n_rows), squeeze=False,
                             sharex=True)
    fig.suptitle(title)
    return fig, axes


def plot_tracking(results: dict, quantity: str = "position", title: str | None = None):
    """Actual vs desired angle (or rate) per joint, one row per run (paper Figs 8–11)."""
    pos = quantity == "position"
    fig, axes = _grid(len(results), title or ("Joint angle tracking" if pos else
                                              "Joint velocity tracking"))
    for row, (label, r) in enumerate(results.items()):
        act, des = (r.q, r.qd) if pos else (r.dq, r.dqd)
        for j in range(2):
            ax = axes[row, j]
            ax.plot(r.t, des[:, j], "k--", lw=1.2, label="desired")
            ax.plot(r.t, act[:, j], lw=1.0, label="actual")
            ax.set_title(f"{label}: {JOINTS[j]}", fontsize=9)
            ax.set_ylabel("θ (rad)" if pos else "θ̇ (rad/s)")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.tight_layout()
    return fig, axes


def plot_errors(results: dict, title: str = "Tracking error", ylim=None):
    """Error e = θd − θ per joint, all runs overlaid (paper Figs 12–13)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.4), squeeze=False)
    fig.suptitle(title)
    for label, r in results.items():
        for j in range(2):
            axes[0, j].plot(r.t, r.error[:, j], lw=0.9, label=label)
    for j in range(2):
        ax = axes[0, j]
        ax.set_title(JOINTS[j], fontsize=9)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("e (rad)")
        ax.grid(alpha=0.3)
        if ylim:
            ax.set_ylim(*ylim)
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return fig, axes


def plot_torques(results: dict, title: str = "Joint torque inputs"):
    """Commanded torque per joint, one row per run (paper Figs 14–15)."""
    fig, axes = _grid(len(results), title)
    for row, (label, r) in enumerate(results.items()):
        for j in range(2):
            ax = axes[row, j]
            ax.plot(r.t, r.tau[:, j], lw=0.6)
            ax.set_title(f"{label}: {JOINTS[j]}", fontsize=9)
            ax.set_ylabel("τ (N·m)")
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.tight_layout()
    return fig, axes


def plot_sliding_surface(results: dict, title: str = "Sliding surface s"):
    """s per joint for every run that recorded controller internals."""
    runs = {k: r for k, r in results.items() if "s" in r.internals}
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.4), squeeze=False)
    fig.suptitle(title)
    for label, r in runs.items():
        for j in range(2):
            axes[0, j].plot(r.t, r.internals["s"][:, j], lw=0.8, label=label)
    for j in range(2):
        axes[0, j].set_title(JOINTS[j], fontsize=9)
        axes[0, j].set_xlabel("t (s)")
        axes[0, j].set_ylabel("s")
        axes[0, j].set_yscale("symlog", linthresh=1.0)
        axes[0, j].grid(alpha=0.3)
    if runs:
        axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return fig, axes


def plot_membership(engine: FuzzyEngine | None = None):
    """Membership functions of s, ṡ and τ_f (paper Fig. 5a–c)."""
    engine = engine or FuzzyEngine()
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2), squeeze=False)
    for ax, mf, name in zip(axes[0], (engine.mf_input, engine.mf_input, engine.mf_output),
                            ("s / S_s", "ṡ / S_ṡ", "τ_f")):
        for i, set_name in enumerate(SET_NAMES):
            ax.plot(engine.universe, mf[i], label=set_name)
        ax.set_xlabel(name)
        ax.set_ylabel("membership")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, ncol=5, loc="upper center", bbox_to_anchor=(1.7, 1.25))
    fig.tight_layout()
    return fig, axes


def plot_control_surface(engine: FuzzyEngine | None = None, points: int = 41):
    """τ_f over the normalised (s, ṡ) plane (paper Fig. 5d)."""
    engine = engine or FuzzyEngine()
    g, S = engine.control_surface(points)
    fig = plt.figure(figsize=(6.5, 5))
    ax = fig.add_subplot(projection="3d")
    X, Y = np.meshgrid(g, g, indexing="ij")
    ax.plot_surface(X, Y, S, cmap="viridis", linewidth=0)
    ax.set_xlabel("s / S_s")
    ax.set_ylabel("ṡ / S_ṡ")
    ax.set_zlabel("τ_f")
    ax.set_title("Fuzzy control surface")
    return fig, np.array([[ax]])


def animate_arms(results: dict, l1: float, l2: float, path, fps: int = 20,
                 duration: float | None = None):
    """GIF of each run's arm (solid) against the desired pose (dashed); returns (fig, axes)."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    labels = list(results)
    fig, axes = plt.subplots(1, len(labels), figsize=(4 * len(labels), 4), squeeze=False)
    reach = l1 + l2
    lines = []
    for ax, label in zip(axes[0], labels):
        ax.set_xlim(-1.1 * reach, 1.1 * reach)
        ax.set_ylim(-1.1 * reach, 1.1 * reach)
        ax.set_aspect("equal")
        ax.set_title(label, fontsize=10)
        ax.grid(alpha=0.3)
        des, = ax.plot([], [], "k--", lw=1.5, label="desired")
        act, = ax.plot([], [], "o-", lw=4, ms=8, color="tab:orange", label="actual")
        txt = ax.text(0.02, 0.95, "", transform=ax.transAxes, fontsize=9)
        lines.append((des, act, txt))
    axes[0, 0].legend(loc="lower left", fontsize=8)
    first = results[labels[0]]
    t_end = first.t[-1] if duration is None else min(duration, first.t[-1])
    frames = np.arange(0.0, t_end, 1.0 / fps)

    def pts(q):
        x1, y1 = l1 * math.cos(q[0]), l1 * math.sin(q[0])
        return [0, x1, x1 + l2 * math.cos(q[0] + q[1])], [0, y1, y1 + l2 * math.sin(q[0] + q[1])]

    def update(t):
        for (des, act, txt), label in zip(lines, labels):
            r = results[label]
            k = min(int(np.searchsorted(r.t, t)), len(r.t) - 1)
            des.set_data(*pts(r.qd[k]))
            act.set_data(*pts(r.q[k]))
            txt.set_text(f"t = {r.t[k]:.2f} s")
        return [x for trio in lines for x in trio]

    anim = FuncAnimation(fig, update, frames=frames, blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    return fig, axes
