"""Plots of the SLAM evaluation (matplotlib, Agg backend; the slam layer does not plot)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from filterpy.stats import covariance_ellipse  # noqa: E402
from matplotlib.patches import Ellipse  # noqa: E402

from slam.evaluation import MethodSummary, RunResult  # noqa: E402

#: a fixed colour per method, so that every figure reads the same
METHOD_COLOURS = {
    "known": "tab:green",
    "nn": "tab:red",
    "jcbb": "tab:blue",
    "lsda": "tab:purple",
    "lsda-literal": "tab:orange",
    "known+ideal": "0.15",
}


def _colour(method: str, i: int) -> str:
    return METHOD_COLOURS.get(method, f"C{i % 10}")


def _mark(ax: plt.Axes, marks: tuple[float, float] | None) -> None:
    """Shade the blind stretch (start, re-entry) of the blind-loop scenario."""
    if marks is not None:
        ax.axvspan(marks[0], marks[1], color="0.85", alpha=0.6, lw=0, label="sensor blind")


def plot_nees(
    curves: Mapping[str, np.ndarray],
    lower: float,
    upper: float,
    dt_s: float,
    title: str,
    path: Path,
    marks: tuple[float, float] | None = None,
) -> None:
    """Average pose NEES per scan step per method, log y axis, the bounds dashed (like the
    paper's Figs. 6 and 7); ``marks`` shades the blind stretch."""
    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=110)
    _mark(ax, marks)
    for i, (method, curve) in enumerate(curves.items()):
        t = np.arange(1, curve.size + 1) * dt_s
        ax.plot(t, curve, lw=0.9, color=_colour(method, i), label=method)
    ax.axhline(lower, color="k", ls="--", lw=0.9)
    ax.axhline(upper, color="k", ls="--", lw=0.9, label=f"95 % bounds [{lower:.2f}, {upper:.2f}]")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("average pose NEES")
    ax.set_title(f"Pose NEES: {title}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


#: the line style of each filter in the side-by-side figure
FILTER_STYLES = {"standard": (":", 0.9), "fej": ("-", 1.1)}


def plot_nees_filters(
    curves: Mapping[tuple[str, str, str], np.ndarray],
    noises: Sequence[str],
    lower: float,
    upper: float,
    dt_s: float,
    title: str,
    path: Path,
    marks: tuple[float, float] | None = None,
) -> None:
    """One panel per noise level: every method's average NEES under every filter (keys
    (filter, noise, method); the colour is the method, the line the filter), log y axis,
    the bounds dashed."""
    fig, axes = plt.subplots(len(noises), 1, figsize=(9, 3.8 * len(noises)), dpi=110,
                             squeeze=False)
    for row, noise in enumerate(noises):
        ax = axes[row][0]
        _mark(ax, marks)
        for i, ((f, n, m), curve) in enumerate(curves.items()):
            if n != noise:
                continue
            ls, lw = FILTER_STYLES.get(f, ("-.", 0.9))
            t = np.arange(1, curve.size + 1) * dt_s
            ax.plot(t, curve, ls=ls, lw=lw, color=_colour(m, i), label=f"{m} ({f})")
        ax.axhline(lower, color="k", ls="--", lw=0.8)
        ax.axhline(upper, color="k", ls="--", lw=0.8,
                   label=f"95 % bounds [{lower:.2f}, {upper:.2f}]")
        ax.set_yscale("log")
        ax.set_ylabel("average pose NEES")
        ax.set_title(f"{noise} noise: dotted = standard EKF, solid = FEJ ({title})", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="upper left", fontsize=7, ncol=2)
    axes[-1][0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_nis(
    summaries: Mapping[str, MethodSummary],
    dt_s: float,
    title: str,
    path: Path,
    marks: tuple[float, float] | None = None,
) -> None:
    """The NIS per degree of freedom summed over the runs at each scan step, per method, with
    each method's 95 % bounds (dashed, its colour), log y axis."""
    fig, ax = plt.subplots(figsize=(9, 4.5), dpi=110)
    _mark(ax, marks)
    for i, (method, s) in enumerate(summaries.items()):
        t = np.arange(1, s.mc_nis.size + 1) * dt_s
        c = _colour(method, i)
        ax.plot(t, s.mc_nis, lw=0.7, color=c, label=method)
        ax.plot(t, s.mc_nis_lower, lw=0.6, ls="--", color=c, alpha=0.7)
        ax.plot(t, s.mc_nis_upper, lw=0.6, ls="--", color=c, alpha=0.7)
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("NIS per degree of freedom (all runs)")
    ax.set_title(f"Joint NIS of the updates: {title}")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


#: half the width of the magnified view of map.png
ZOOM_HALF_WIDTH_M = 20.0


def _draw_map(
    ax: plt.Axes,
    run: RunResult,
    true_landmarks: np.ndarray,
    true_path: np.ndarray,
    colour: str,
    ms: float,
) -> None:
    ax.plot(true_path[:, 0], true_path[:, 1], color="0.5", lw=1.0, label="true path")
    est = run.est_poses[: run.scans_done]
    ax.plot(est[:, 0], est[:, 1], color=colour, lw=0.9, label="estimated path")
    ax.plot(true_landmarks[:, 0], true_landmarks[:, 1], "k*", ms=3.5 * ms, label="true landmark")
    lms = run.final_landmarks
    ax.plot(lms[:, 0], lms[:, 1], "+", color=colour, ms=4 * ms, label="estimated landmark")
    for xy, cov in zip(lms, run.final_landmark_covs):
        angle, w, h = covariance_ellipse(cov, deviations=2)
        ax.add_patch(
            Ellipse(
                xy,
                2 * w,
                2 * h,
                angle=math.degrees(angle),
                fill=False,
                lw=0.5,
                color=colour,
                alpha=0.8,
            )
        )


def plot_maps(
    runs: Mapping[str, RunResult],
    true_landmarks: np.ndarray,
    true_path: np.ndarray,
    title: str,
    path: Path,
) -> None:
    """One panel per method: true landmarks (*), estimated landmarks (+) with 2-sigma
    ellipses, the true and the estimated path, and a magnified view of the end of the route
    (like the paper's Figs. 3 to 5)."""
    n = len(runs)
    cols = min(n, 2)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.5 * cols, 5.5 * rows), dpi=100, squeeze=False)
    for i, (method, run) in enumerate(runs.items()):
        ax = axes[i // cols][i % cols]
        colour = _colour(method, i)
        _draw_map(ax, run, true_landmarks, true_path, colour, ms=1.0)
        # the partial magnified view (the paper's Figs. 3b-5b): the end of the route
        centre = true_path[-1, :2]
        inset = ax.inset_axes((0.02, 0.02, 0.36, 0.36))
        _draw_map(inset, run, true_landmarks, true_path, colour, ms=1.6)
        inset.set_xlim(centre[0] - ZOOM_HALF_WIDTH_M, centre[0] + ZOOM_HALF_WIDTH_M)
        inset.set_ylim(centre[1] - ZOOM_HALF_WIDTH_M, centre[1] + ZOOM_HALF_WIDTH_M)
        inset.set_xticks([])
        inset.set_yticks([])
        inset.set_aspect("equal")
        ax.indicate_inset_zoom(inset, edgecolor="0.3")
        totals = run.totals()
        failed = " (failed)" if run.failure else ""
        ax.set_title(
            f"{method}{failed}: FP {totals['fp']}, duplicates {run.duplicates}", fontsize=10
        )
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.grid(True, alpha=0.3)
        if i == 0:
            ax.legend(loc="upper right", fontsize=7)
    for j in range(n, rows * cols):
        axes[j // cols][j % cols].axis("off")
    fig.suptitle(f"Estimated map and path against the truth: {title}")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
