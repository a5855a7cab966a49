"""Aggregate statistics of the comparison, computed with ``rliable`` (Agarwal et al., NeurIPS 2021).

Scores are position RMSEs (m, lower is better) in a ``(runs, starts)`` matrix: one row per training seed of an
agent (a deterministic baseline is one run), one column per test start. Following rliable's convention the
starts play the role of tasks:

* :func:`iqm_interval` — interquartile mean over all runs × starts with a 95 % stratified-bootstrap interval
  (``task_bootstrap=True``: runs *and* starts are resampled, so a baseline's interval reflects its starts);
* :func:`change_interval` — ``IQM(agent) / IQM(base) − 1`` with a 95 % interval from rliable's independent
  stratified bootstrap of the two matrices;
* :func:`improvement_probability` — rliable's probability of improvement ``P(agent's RMSE < base's RMSE)`` on a
  start (Mann–Whitney per start, averaged), with its interval;
* :func:`worst_seed_change` — the largest per-seed change of the mean RMSE against the base (no statistics: the
  worst training seed as it is).

rliable draws its bootstrap indices from NumPy's global generator; every function seeds it (``seed``) so the
tables are reproducible.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "BOOTSTRAP_REPS",
    "IMPROVEMENT_REPS",
    "interquartile_mean",
    "probability_of_improvement",
    "iqm_interval",
    "change_interval",
    "improvement_probability",
    "worst_seed_change",
    "interval_cell",
    "interval_table",
]

#: Bootstrap resamples per interval (IQM and change).
BOOTSTRAP_REPS = 2000
#: Resamples of the probability-of-improvement interval: rliable runs one Mann–Whitney test per start and
#: resample (about 0.1 s per resample at 100 starts), so fewer.
IMPROVEMENT_REPS = 50


def _library():
    from rliable import library

    return library


def interquartile_mean(scores: ArrayLike) -> float:
    """rliable's ``metrics.aggregate_iqm`` (SciPy's ``trim_mean(scores, 0.25, axis=None)``), bit for bit, without
    SciPy's array-API dispatch around it: that wrapper was most of a table's time (2000 resamples per interval, each
    one call; 40 % of the comparison grid's own run time in the tests)."""
    values = np.ravel(np.asarray(scores, dtype=np.float64))
    cut = int(0.25 * values.size)
    # the same partition SciPy takes, so the same elements in the same order are summed
    return float(np.mean(np.partition(values, (cut, values.size - cut - 1))[cut : values.size - cut]))


def probability_of_improvement(scores_x: ArrayLike, scores_y: ArrayLike) -> float:
    """rliable's ``metrics.probability_of_improvement`` (``P(X > Y)`` per task, ties one half, averaged over the
    tasks), bit for bit, counted pairwise for all tasks at once instead of one SciPy Mann–Whitney test per task:
    its U statistic is the same count of pairs (ranks are halves, their sums exact in floating point), and the
    Mann–Whitney calls were 6 s of every table cell's interval."""
    x, y = np.asarray(scores_x, dtype=np.float64), np.asarray(scores_y, dtype=np.float64)
    above = (x[:, None, :] > y[None, :, :]).sum(axis=(0, 1))
    ties = (x[:, None, :] == y[None, :, :]).sum(axis=(0, 1))
    per_task = (above + 0.5 * ties) / (x.shape[0] * y.shape[0])
    if x.shape[0] == y.shape[0]:  # rliable's shortcut for identical columns (the same value, 0.5, by symmetry)
        per_task[(x == y).all(axis=0)] = 0.5
    return float(np.mean(per_task))


def _matrix(scores: ArrayLike, name: str) -> NDArray[np.float64]:
    array = np.asarray(scores, dtype=np.float64)
    if array.ndim == 1:
        array = array[None]
    if array.ndim != 2 or array.size == 0 or not np.isfinite(array).all():
        raise ValueError(f"{name} must be a finite (runs, starts) matrix, got shape {np.shape(scores)}")
    return array


def _estimate(data: Any, func, seed: int, task_bootstrap: bool, reps: int = BOOTSTRAP_REPS) -> tuple[float, ...]:
    library = _library()
    np.random.seed(seed)  # noqa: NPY002 - rliable's StratifiedBootstrap draws its indices from np.random
    point, interval = library.get_interval_estimates({"x": data}, func, reps=reps, task_bootstrap=task_bootstrap)
    low, high = np.asarray(interval["x"]).reshape(2)
    return float(np.asarray(point["x"]).reshape(())), float(low), float(high)


def iqm_interval(scores: ArrayLike, seed: int = 0) -> dict[str, float]:
    """``{"iqm", "low", "high"}``: the interquartile mean of a (runs, starts) matrix and its 95 % interval."""
    matrix = _matrix(scores, "scores")
    iqm, low, high = _estimate(matrix, lambda x: np.array([interquartile_mean(x)]), seed, task_bootstrap=True)
    return {"iqm": iqm, "low": low, "high": high}


def change_interval(agent: ArrayLike, base: ArrayLike, seed: int = 0) -> dict[str, float]:
    """``{"change", "low", "high"}``: ``IQM(agent) / IQM(base) − 1`` (negative: the agent's RMSE is lower) with a
    95 % interval from rliable's independent stratified bootstrap of the agent's and the base's matrices."""
    pair = (_matrix(agent, "agent"), _matrix(base, "base"))

    def change(a: NDArray, b: NDArray) -> NDArray:
        return np.array([interquartile_mean(a) / max(interquartile_mean(b), 1e-12) - 1.0])

    value, low, high = _estimate(pair, change, seed, task_bootstrap=False)
    return {"change": value, "low": low, "high": high}


def improvement_probability(agent: ArrayLike, base: ArrayLike, seed: int = 0) -> dict[str, float]:
    """``{"p", "low", "high"}``: rliable's probability that the agent's RMSE on a start is below the base's
    (ties count one half), averaged over the starts, with its 95 % interval."""
    pair = (-_matrix(agent, "agent"), -_matrix(base, "base"))  # rliable: higher is better
    p, low, high = _estimate(pair, probability_of_improvement, seed, False, IMPROVEMENT_REPS)
    return {"p": p, "low": low, "high": high}


def worst_seed_change(agent: ArrayLike, base: ArrayLike) -> float:
    """The largest ``mean_starts(agent seed) / mean_starts(base) − 1`` over the agent's training seeds."""
    agent_matrix, base_matrix = _matrix(agent, "agent"), _matrix(base, "base")
    return float(agent_matrix.mean(axis=1).max() / base_matrix.mean() - 1.0)


def interval_cell(entry: dict[str, Any], note: str = "") -> str:
    """One table cell of a bounds table: ``IQM [low, high]``, then ``, ±x %`` where ``entry`` has a ``"change"``
    (:func:`change_interval`), ``; note`` where given, ``, n failures`` where ``entry["failures"]`` > 0; ``entry``
    holds ``"iqm"`` (:func:`iqm_interval`)."""
    iqm = entry["iqm"]
    cell = f"{iqm['iqm']:.3f} [{iqm['low']:.3f}, {iqm['high']:.3f}]"
    if "change" in entry:
        cell += f", {100 * entry['change']['change']:+.1f} %"
    if note:
        cell += f"; {note}"
    if entry["failures"]:
        cell += f", {entry['failures']} failures"
    return cell


def interval_table(
    rows: dict[str, dict[str, dict[str, Any]]],
    columns: Sequence[str],
    first_column: str,
    note: Callable[[dict[str, Any]], str] | None = None,
) -> list[str]:
    """The markdown lines of a bounds table: one row per ``rows`` key, one :func:`interval_cell` per column
    (``rows[name][column]``; – where a row has no entry), ``note(entry)`` as each cell's note."""
    lines = ["| " + " | ".join([first_column, *columns]) + " |", "|---|" + "---|" * len(columns)]
    for name, by_column in rows.items():
        cells = [
            "–" if entry is None else interval_cell(entry, note(entry) if note else "")
            for entry in (by_column.get(column) for column in columns)
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return lines
