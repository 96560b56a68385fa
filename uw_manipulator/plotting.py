"""Figures like the paper's; every figure function returns ``(fig, axes)`` and never shows
them; :func:`animate_arms` writes a GIF with Pillow.

Inputs are ``{label: SimResult}`` mappings (ordered); angles in rad, torques in N·m, time in s.
"""

from __future__ import annotations

import math

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from uw_manipulator.fuzzy import SET_NAMES, FuzzyEngine  # noqa: E402

JOINTS = ("joint 1", "joint 2")

#: Time series of more than 4 × this many samples are drawn through :func:`envelope` (an axes is
#: about 450 pixels wide; a 0.1 ms run has 100,000 samples).
BUCKETS = 1000


def envelope(t, y, buckets: int = BUCKETS):
    """The first, lowest, highest and last sample of each of ``buckets`` consecutive runs of
    samples, in time order (the M4 reduction): drawn as a line with a bucket or two per pixel
    column, it lights the pixels that all samples light, to within a pixel, at a fraction of
    the cost (a 0.1 ms run: 100,000 samples → 4,000).

    Returns ``(t, y)`` unchanged when there are fewer than ``4 * buckets`` samples; the last
    ``len(y) % buckets`` samples are kept as they are.
    """
    t, y = np.asarray(t), np.asarray(y)
    n = len(y)
    if n < 4 * buckets:
        return t, y
    k = n // buckets                                       # samples per bucket; the rest
    rows = _finite(y[:k * buckets].reshape(buckets, k))    # (< buckets) are kept as they are
    picks = np.column_stack([np.zeros(buckets, int), np.nanargmin(rows, axis=1),
                             np.nanargmax(rows, axis=1), np.full(buckets, k - 1)])
    idx = (np.sort(picks, axis=1) + k * np.arange(buckets)[:, None]).ravel()
    idx = np.concatenate([idx, np.arange(k * buckets, n)])
    return t[idx], y[idx]


def _finite(a):
    """``a`` with NaN where it is not finite, and rows that are all NaN set to 0 (so that
    nanargmin/nanargmax pick something; the first and last sample keep the gaps)."""
    a = np.where(np.isfinite(a), a, np.nan)
    a[np.all(np.isnan(a), axis=1)] = 0.0
    return a


def _margins(fig, top: float = 0.7, left: float = 0.95, right: float = 0.15,
             bottom: float = 0.5, hgap: float = 0.45, wgap: float = 0.95) -> None:
    """Fixed margins and gaps between axes, in inches, wide enough for the titles, tick labels
    and axis labels of these figures.  Used instead of ``tight_layout``, which draws the
    figure once more to measure every text: about 40 % of the time of a figure."""
    w, h = fig.get_size_inches()
    rows, cols = fig.axes[0].get_subplotspec().get_gridspec().get_geometry()
    ax_w = (w - left - right - (cols - 1) * wgap) / cols
    ax_h = (h - top - bottom - (rows - 1) * hgap) / rows
    fig.subplots_adjust(left=left / w, right=1 - right / w, bottom=bottom / h, top=1 - top / h,
                        wspace=wgap / ax_w, hspace=hgap / ax_h)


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
            ax.plot(*envelope(r.t, des[:, j]), "k--", lw=1.2, label="desired")
            ax.plot(*envelope(r.t, act[:, j]), lw=1.0, label="actual")
            ax.set_title(f"{label}: {JOINTS[j]}", fontsize=9, y=1.0)
            ax.set_ylabel("θ (rad)" if pos else "θ̇ (rad/s)")
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    _margins(fig)
    return fig, axes


def plot_errors(results: dict, title: str = "Tracking error", ylim=None):
    """Error e = θd − θ per joint, all runs overlaid (paper Figs 12–13)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.4), squeeze=False)
    fig.suptitle(title)
    for label, r in results.items():
        for j in range(2):
            axes[0, j].plot(*envelope(r.t, r.error[:, j]), lw=0.9, label=label)
    for j in range(2):
        ax = axes[0, j]
        ax.set_title(JOINTS[j], fontsize=9, y=1.0)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("e (rad)")
        ax.grid(alpha=0.3)
        if ylim:
            ax.set_ylim(*ylim)
    axes[0, 0].legend(fontsize=8)
    _margins(fig)
    return fig, axes


def plot_torques(results: dict, title: str = "Joint torque inputs"):
    """Commanded torque per joint, one row per run (paper Figs 14–15)."""
    fig, axes = _grid(len(results), title)
    for row, (label, r) in enumerate(results.items()):
        for j in range(2):
            ax = axes[row, j]
            ax.plot(*envelope(r.t, r.tau[:, j]), lw=0.6)
            ax.set_title(f"{label}: {JOINTS[j]}", fontsize=9, y=1.0)
            ax.set_ylabel("τ (N·m)")
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    _margins(fig)
    return fig, axes


def plot_sliding_surface(results: dict, title: str = "Sliding surface s"):
    """s per joint for every run that recorded controller internals."""
    runs = {k: r for k, r in results.items() if "s" in r.internals}
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.4), squeeze=False)
    fig.suptitle(title)
    for label, r in runs.items():
        for j in range(2):
            axes[0, j].plot(*envelope(r.t, r.internals["s"][:, j]), lw=0.8, label=label)
    for j in range(2):
        axes[0, j].set_title(JOINTS[j], fontsize=9, y=1.0)
        axes[0, j].set_xlabel("t (s)")
        axes[0, j].set_ylabel("s")
        axes[0, j].set_yscale("symlog", linthresh=1.0)
        axes[0, j].grid(alpha=0.3)
    if runs:
        axes[0, 0].legend(fontsize=8)
    _margins(fig)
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
    _margins(fig, top=0.55, left=0.8, wgap=0.8)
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


#: GIF palette (index: RGB): background, ink, grid, actual arm (matplotlib's tab:orange), desired.
_PALETTE = [(255, 255, 255), (0, 0, 0), (225, 225, 225), (255, 127, 14), (60, 60, 60)]
_WHITE, _INK, _GRID, _ARM, _DESIRED = range(5)


def _dashed(draw, p, q, width, dash=9.0, gap=6.0):
    """A dashed segment from ``p`` to ``q`` (pixels); Pillow draws solid lines only."""
    length = math.hypot(q[0] - p[0], q[1] - p[1])
    if length == 0:
        return
    ux, uy = (q[0] - p[0]) / length, (q[1] - p[1]) / length
    s = 0.0
    while s < length:
        e = min(s + dash, length)
        draw.line([(p[0] + ux * s, p[1] + uy * s), (p[0] + ux * e, p[1] + uy * e)],
                  fill=_DESIRED, width=width)
        s = e + gap


def animate_arms(results: dict, l1: float, l2: float, path, fps: int = 20,
                 duration: float | None = None, size: int = 320) -> int:
    """GIF of each run's arm (solid, joints as dots) against the desired pose (dashed, drawn
    over it), one panel per run, side by side; returns the number of frames.

    Drawn with Pillow straight into a 5-colour palette image (no matplotlib figure per frame,
    no colour quantisation).

    Parameters
    ----------
    results : dict
        ``{label: SimResult}``; the frames follow the first run's time.
    l1, l2 : float
        Link lengths, m.
    path : path
        The GIF to write.
    fps : int
        Frames per second of sim time (and of playback).
    duration : float, optional
        Sim time shown, s (default: the whole first run).
    size : int
        Panel width and height, pixels.
    """
    from PIL import Image, ImageDraw, ImageFont

    labels = list(results)
    first = results[labels[0]]
    t_end = first.t[-1] if duration is None else min(duration, first.t[-1])
    frames_t = np.arange(0.0, t_end, 1.0 / fps)
    reach = 1.1 * (l1 + l2)
    scale = size / (2 * reach)                          # pixels per metre
    font = ImageFont.load_default(size=max(10, size // 24))

    def px(i, x, y):
        """Panel ``i``'s pixel of the point (x, y) m (y up)."""
        return (i * size + size / 2 + x * scale, size / 2 - y * scale)

    def pose(q):
        x1, y1 = l1 * math.cos(q[0]), l1 * math.sin(q[0])
        a = q[0] + q[1]
        return [(0.0, 0.0), (x1, y1), (x1 + l2 * math.cos(a), y1 + l2 * math.sin(a))]

    background = Image.new("P", (size * len(labels), size), _WHITE)
    background.putpalette([c for rgb in _PALETTE for c in rgb])
    draw = ImageDraw.Draw(background)
    grid = [g for g in matplotlib.ticker.MaxNLocator(8).tick_values(-reach, reach)
            if abs(g) < reach]
    for i, label in enumerate(labels):
        for g in grid:
            draw.line([px(i, g, -reach), px(i, g, reach)], fill=_GRID)
            draw.line([px(i, -reach, g), px(i, reach, g)], fill=_GRID)
        draw.rectangle([i * size, 0, (i + 1) * size - 1, size - 1], outline=_INK)
        draw.text((i * size + size / 2, 6), str(label), fill=_INK, font=font, anchor="ma")
    y = size - 10
    _dashed(draw, (10, y), (40, y), 2)
    draw.text((46, y), "desired", fill=_INK, font=font, anchor="lm")
    draw.line([(110, y), (140, y)], fill=_ARM, width=5)
    draw.text((146, y), "actual", fill=_INK, font=font, anchor="lm")

    frames = []
    for t in frames_t:
        img = background.copy()
        draw = ImageDraw.Draw(img)
        for i, label in enumerate(labels):
            r = results[label]
            k = min(int(np.searchsorted(r.t, t)), len(r.t) - 1)
            act = [px(i, *p) for p in pose(r.q[k])]
            draw.line(act, fill=_ARM, width=6, joint="curve")
            for x, yy in act:
                draw.ellipse([x - 5, yy - 5, x + 5, yy + 5], fill=_ARM)
            # The desired pose on top, so that it shows where the arm covers it.
            des = [px(i, *p) for p in pose(r.qd[k])] if np.all(np.isfinite(r.qd[k])) else []
            for a, b in zip(des, des[1:]):
                _dashed(draw, a, b, 2)
            draw.text(((i + 1) * size - 8, size - 6), f"t = {r.t[k]:.2f} s", fill=_INK,
                      font=font, anchor="rs")
        frames.append(img)
    if not frames:
        frames = [background]
    frames[0].save(path, save_all=True, append_images=frames[1:],
                   duration=round(1000 / fps), loop=0)
    return len(frames)
