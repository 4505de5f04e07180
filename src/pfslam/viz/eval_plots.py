"""Plots of the evaluation results of :mod:`pfslam.eval`.

* relation errors (Kümmerle et al., AuRo 2009): histograms of the translational and rotational errors
  and the translational error over the time of each relation's first end;
* absolute trajectory error (Sturm et al., IROS 2012): the aligned estimate over the reference and the
  position error over time;
* NEES / NIS averages with their chi-square bounds (Bar-Shalom et al. 2001, sec. 5.4.2).

Each function builds a :class:`matplotlib.figure.Figure` on the Agg canvas (no pyplot, no global
backend state; matplotlib is imported inside the functions), writes it to ``path`` when given and
returns it.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.figure import Figure

    from pfslam.eval.consistency import ConsistencyResult
    from pfslam.eval.relations import RelationError
    from pfslam.eval.trajectory import ATEResult

__all__ = ["plot_ate", "plot_nees", "plot_relation_errors"]


def _figure(figsize: tuple[float, float]) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Figure, path: str | Path | None, dpi: int) -> None:
    if path is not None:
        fig.savefig(Path(path), dpi=dpi)


def plot_relation_errors(
    result: RelationError, path: str | Path | None = None, *, title: str | None = None, dpi: int = 120
) -> Figure:
    """Histograms of ``|e_xy|`` and ``|e_θ|`` and ``|e_xy|`` over time of the matched relations.

    Parameters
    ----------
    result : RelationError
        From :func:`pfslam.eval.relation_error`; ``result.n`` may be 0 (empty axes).
    path : str or Path, optional
        PNG (or any format matplotlib writes) to save to.
    title : str, optional
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = _figure((10.0, 6.5))
    gs = fig.add_gridspec(2, 2)
    ax_ht = fig.add_subplot(gs[0, 0])
    ax_hr = fig.add_subplot(gs[0, 1])
    ax_t = fig.add_subplot(gs[1, :])
    s = result.summary()
    trans = np.asarray(result.trans)
    rot = np.degrees(np.asarray(result.rot))
    if result.n:
        ax_ht.hist(trans, bins=min(60, max(5, result.n // 10)), color="tab:blue")
        ax_hr.hist(rot, bins=min(60, max(5, result.n // 10)), color="tab:orange")
        t0 = float(np.min(result.t1))
        order = np.argsort(result.t1, kind="stable")
        ax_t.plot(result.t1[order] - t0, trans[order], ".", ms=3, color="tab:blue")
        ax_t.axhline(s["trans_mean"], color="k", lw=1, ls="--", label=f"mean {s['trans_mean']:.3f} m")
        ax_t.legend(loc="upper left")
    ax_ht.set_xlabel("translational error |e_xy| [m]")
    ax_ht.set_ylabel("relations")
    ax_hr.set_xlabel("rotational error |e_θ| [deg]")
    ax_t.set_xlabel("time of the relation's first pose, from the first [s]")
    ax_t.set_ylabel("|e_xy| [m]")
    head = title + ": " if title else ""
    if result.n:
        fig.suptitle(
            f"{head}{s['n']} relations ({s['unmatched']} unmatched): "
            f"{s['trans_mean']:.3f} ± {s['trans_std']:.3f} m, "
            f"{s['rot_mean_deg']:.2f} ± {s['rot_std_deg']:.2f}°"
        )
    else:
        fig.suptitle(f"{head}no matched relation ({s['unmatched']} unmatched)")
    _save(fig, path, dpi)
    return fig


def plot_ate(
    result: ATEResult, path: str | Path | None = None, *, title: str | None = None, dpi: int = 120
) -> Figure:
    """The (aligned) estimate over the reference, and the position error over time.

    Parameters
    ----------
    result : ATEResult
        From :func:`pfslam.eval.ate`.
    path : str or Path, optional
    title : str, optional
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = _figure((11.0, 5.0))
    ax_xy, ax_e = fig.subplots(1, 2, width_ratios=[1.2, 1.0])
    if result.n:
        ref = result.reference
        ax_xy.plot(ref[:, 0], ref[:, 1], "-", color="0.3", lw=1.2, label="reference")
        lab = "estimate (aligned)" if result.aligned else "estimate"
        ax_xy.plot(result.estimate[:, 0], result.estimate[:, 1], "-", color="tab:red", lw=1.0, label=lab)
        ax_xy.legend(loc="best")
        ax_e.plot(result.t - result.t[0], result.error_xy, "-", color="tab:red", lw=1.0)
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_xy.set_xlabel("x [m]")
    ax_xy.set_ylabel("y [m]")
    ax_e.set_xlabel("time from the first pose [s]")
    ax_e.set_ylabel("position error [m]")
    s = result.summary()
    head = title + ": " if title else ""
    if result.n:
        fig.suptitle(
            f"{head}ATE over {s['n']} poses: RMSE {s['ate_rmse']:.3f} m, mean {s['ate_mean']:.3f} m, "
            f"max {s['ate_max']:.3f} m"
        )
    else:
        fig.suptitle(f"{head}no associated poses")
    _save(fig, path, dpi)
    return fig


def plot_nees(
    result: ConsistencyResult,
    path: str | Path | None = None,
    *,
    label: str = "NEES",
    title: str | None = None,
    dpi: int = 120,
) -> Figure:
    """Average NEES (or NIS) per step with its two-sided chi-square bounds.

    Parameters
    ----------
    result : ConsistencyResult
        From :func:`pfslam.eval.consistency`.
    path : str or Path, optional
    label : str
        What the values are (``"NEES"`` or ``"NIS"``).
    title : str, optional
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = _figure((9.0, 4.0))
    ax = fig.subplots()
    k = np.arange(result.mean.shape[0])
    ax.plot(k, result.mean, "-", color="tab:blue", lw=1.0, label=f"average {label}")
    ax.plot(k, result.lower, "--", color="k", lw=1.0, label=f"{100 * (1 - result.alpha):.0f} % bounds")
    ax.plot(k, result.upper, "--", color="k", lw=1.0)
    ax.axhline(result.dof, color="0.5", lw=0.8, ls=":", label=f"dof = {result.dof:g}")
    ax.set_xlabel("step")
    ax.set_ylabel(label)
    ax.legend(loc="best", fontsize="small")
    head = title + ": " if title else ""
    runs = int(result.runs.max()) if result.runs.size else 0
    ax.set_title(f"{head}{label} over {runs} runs, {100 * result.fraction_inside:.1f} % of steps inside")
    _save(fig, path, dpi)
    return fig
