"""Learning curves of training runs (``laeo plot RUN_DIR [RUN_DIR ...] --out curves.png``).

Reads each run's ``metrics.jsonl`` (:mod:`laeo_algo.metrics`) and draws, over gradient steps,
the evaluation success rate (with its binomial standard error as a band) and the critic's
accuracy (``critic_acc``; methods without one, such as ``bc``, leave that panel), one line per
run on one figure. Needs matplotlib (``pip install 'laeo[plots]'``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from laeo_algo.errors import RunError
from laeo_algo.metrics import METRICS_FILE, read_metrics


def load_runs(run_dirs: Sequence[str | os.PathLike[str]]) -> dict[str, list[dict[str, Any]]]:
    """Run label -> its metrics records; :class:`RunError` naming a dir without metrics."""
    runs: dict[str, list[dict[str, Any]]] = {}
    for d in run_dirs:
        p = Path(d)
        if not p.exists():
            raise RunError(f"run directory {p} does not exist; pass a directory `laeo train` wrote")
        if p.is_dir() and not (p / METRICS_FILE).is_file():
            raise RunError(
                f"{p} has no {METRICS_FILE}; pass a run directory written by `laeo train` "
                "(runs trained before metrics streaming have none)"
            )
        label = p.name if p.is_dir() else p.parent.name
        while label in runs:
            label += "'"
        runs[label] = read_metrics(p)
    return runs


def plot_runs(
    run_dirs: Sequence[str | os.PathLike[str]],
    out: str | os.PathLike[str],
    title: str | None = None,
) -> Path:
    """Draw success rate and critic accuracy over steps of every run to the PNG ``out``."""
    runs = load_runs(run_dirs)
    try:
        import matplotlib
    except ImportError:
        raise RunError("laeo plot needs matplotlib; pip install 'laeo[plots]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_s, ax_c) = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    drawn = 0
    for label, records in runs.items():
        ev = [r for r in records if r.get("eval_success_rate") is not None]
        if ev:
            steps = [r["step"] for r in ev]
            rate = [100 * r["eval_success_rate"] for r in ev]
            (line,) = ax_s.plot(steps, rate, marker="o", ms=3, label=label)
            se = [100 * (r.get("eval_stderr") or 0.0) for r in ev]
            low = [a - b for a, b in zip(rate, se, strict=True)]
            high = [a + b for a, b in zip(rate, se, strict=True)]
            ax_s.fill_between(steps, low, high, color=line.get_color(), alpha=0.15)
            drawn += 1
        acc = [r for r in records if r.get("critic_acc") is not None]
        if acc:
            ax_c.plot([r["step"] for r in acc], [r["critic_acc"] for r in acc], label=label)
            drawn += 1
    if not drawn:
        plt.close(fig)
        raise RunError(
            f"{', '.join(map(str, run_dirs))}: no evaluation success and no critic_acc in the "
            "metrics to draw; train with --eval-every > 0 (and a method with a critic)"
        )
    ax_s.set(xlabel="gradient step", ylabel="success rate (%)", title="evaluation success")
    ax_s.set_ylim(-2, 102)
    ax_c.set(xlabel="gradient step", ylabel="accuracy", title="critic accuracy (critic_acc)")
    for ax in (ax_s, ax_c):
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "not in these runs", ha="center", transform=ax.transAxes)
    if title:
        fig.suptitle(title)
    path = Path(out)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def plot_online_curve(doc: dict[str, Any], out: str | os.PathLike[str], title: str) -> Path:
    """Draw an online run's evaluator success over env steps (``curve.json``'s ``points``,
    with the binomial s.e. as a band; ``trainer_points`` of a shipped run as a dashed line) to
    the PNG ``out``."""
    try:
        import matplotlib
    except ImportError:
        raise RunError("plotting needs matplotlib; pip install 'laeo[plots]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.2), constrained_layout=True)
    shipped = bool(doc.get("trainer_points"))
    series = [("shipped actors" if shipped else "evaluator (mode policy)", doc["points"], "-")]
    if shipped:
        series.append(("trainer (float32)", doc["trainer_points"], "--"))
    for label, points, style in series:
        steps = [p["env_steps"] for p in points]
        rate = [100 * p["success_rate"] for p in points]
        (line,) = ax.plot(steps, rate, style, marker="o", ms=3, label=label)
        if style == "-":
            se = [100 * p["stderr"] for p in points]
            low = [a - b for a, b in zip(rate, se, strict=True)]
            high = [a + b for a, b in zip(rate, se, strict=True)]
            ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.15)
    episodes = doc["points"][0]["episodes"]
    ax.set(xlabel="env steps", ylabel=f"success (%, {episodes} episodes)", title=title)
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    path = Path(out)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


__all__ = ["load_runs", "plot_online_curve", "plot_runs"]
