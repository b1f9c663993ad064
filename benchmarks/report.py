"""The one JSON shape every `nudge bench` prints (DESIGN.md), its provenance, and its plots."""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def code_version() -> str:
    from core.provenance import code_version as version

    return version()


def provenance(seed: int | None, settings: Mapping[str, Any]) -> dict[str, Any]:
    """What made a result: code version, seed, the settings that change results, the machine."""
    return {
        "code_version": code_version(),
        "seed": seed,
        "settings": dict(settings),
        "python": platform.python_version(),
        "machine": platform.machine(),
        "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def curve(rows: Sequence[Sequence[float]] | np.ndarray) -> dict[str, list[float]]:
    """{"mean", "se"} over runs of a (runs, steps) array; se is the standard error."""
    a = np.asarray(rows, dtype=float)
    n = np.sum(np.isfinite(a), axis=0)  # NaN: a run that had no value there
    mean = np.nanmean(np.where(n > 0, a, 0.0), axis=0)
    var = np.nanvar(np.where(n > 1, a, 0.0), axis=0, ddof=1) if a.shape[0] > 1 else np.zeros(a.shape[1])
    se = np.where(n > 1, np.sqrt(var / np.maximum(n, 1)), 0.0)
    return {"mean": [round(float(v), 4) for v in mean],
            "se": [round(float(v), 4) for v in se]}


def plot_curves(
    path: Path,
    curves: Mapping[str, Mapping[str, Sequence[float]]],
    *,
    xlabel: str,
    ylabel: str,
    title: str,
    ylim: tuple[float, float] | None = None,
) -> str:
    """A PNG of mean curves with a shaded standard error band; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    for name, c in curves.items():
        mean, se = np.asarray(c["mean"]), np.asarray(c["se"])
        x = np.arange(len(mean))
        ax.plot(x, mean, label=name)
        ax.fill_between(x, mean - se, mean + se, alpha=0.25)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if ylim:
        ax.set_ylim(*ylim)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return str(path)


def summary(
    experiment: str,
    config: dict[str, Any],
    curves: dict[str, Any],
    figures: dict[str, Any],
    plots: list[str],
    started: float,
    out: Path,
    raw: Any = None,
) -> dict[str, Any]:
    """The summary dict; also writes it (and the raw results) into `out`."""
    result = {
        "experiment": experiment,
        "config": config,
        "curves": curves,
        "figures": figures,
        "plots": plots,
        "seconds": round(time.perf_counter() - started, 2),
        "provenance": provenance(config.get("seed"), config),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{experiment}.json").write_text(json.dumps(result, indent=1))
    if raw is not None:
        (out / f"{experiment}-raw.json").write_text(json.dumps(raw))
    return result
