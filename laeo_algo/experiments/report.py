"""Render experiment JSON into Markdown tables and matplotlib figures, deterministically.

:func:`render` is a pure function of the JSON files: the same files give byte-identical output
(the tests check the committed tables and figures against the committed JSON).
:func:`write_report` writes the files and replaces the generated block of
``docs/results/README.md`` between ``<!-- results:SCALE:begin -->`` and ``<!-- results:SCALE:end -->``.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from laeo_algo.experiments.specs import EXPERIMENTS

METHOD_NAMES = {
    "laeo": "LAEO",
    "oril": "ORIL",
    "purl": "PURL",
    "bc": "BC",
    "gcrl": "GCRL",
    "td3bc_oracle": "TD3+BC (oracle reward)",
    "cem": "CEM over the LAEO critic",
    "random": "random actions",
}


def read_payloads(results_dir: str | os.PathLike[str], scale: str) -> dict[str, dict[str, Any]]:
    """Experiment name -> payload of every results file of a scale, in experiment order."""
    payloads = {}
    for name in EXPERIMENTS:
        path = Path(results_dir) / scale / f"{name}.json"
        if not path.exists():
            continue
        try:
            payloads[name] = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(
                f"{path} is not valid JSON ({e}); delete it to rerun that experiment"
            ) from None
    return payloads


def load_results(results_dir: str | os.PathLike[str], scale: str) -> list[dict[str, Any]]:
    """The experiment payloads of a scale, in experiment order (at least one)."""
    payloads = list(read_payloads(results_dir, scale).values())
    if not payloads:
        raise FileNotFoundError(
            f"no experiment results in {Path(results_dir) / scale}; "
            f"run `laeo reproduce all --scale {scale}` first"
        )
    return payloads


def cell_stats(records: list[dict[str, Any]]) -> tuple[float, float, int]:
    """(mean, standard error over seeds, seeds) of per-seed success rates."""
    rates = np.array([r["success_rate"] for r in records], dtype=np.float64)
    if rates.size == 0:
        return float("nan"), float("nan"), 0
    se = float(rates.std(ddof=1) / np.sqrt(rates.size)) if rates.size > 1 else float("nan")
    return float(rates.mean()), se, int(rates.size)


def _grouped(payload: dict[str, Any]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    cells: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for rec in payload["records"]:
        cells.setdefault((rec["row"], rec["method"]), []).append(rec)
    return cells


def _fmt(mean: float, se: float, n: int, planned: int) -> str:
    if n == 0:
        return "—"
    text = f"{100 * mean:.1f}" + (f" ± {100 * se:.1f}" if np.isfinite(se) else "")
    return text if n == planned else f"{text} ({n} seeds)"


def compute_seconds(payloads: list[dict[str, Any]]) -> float:
    """Training (once per distinct run) plus evaluation time of every record."""
    train: dict[str, float] = {}
    evals: dict[str, float] = {}
    for p in payloads:
        for rec in p["records"]:
            train[rec["fit_key"]] = rec["train_seconds"]
            evals[rec["key"]] = rec["eval_seconds"]
    return sum(train.values()) + sum(evals.values())


def experiment_table(payload: dict[str, Any], figure: str | None = None) -> str:
    """Markdown section of one experiment: claim, table, settings, figure link."""
    scale = payload["scale"]
    seeds = len(
        scale["multitask_seeds"] if payload["experiment"] == "multitask" else scale["seeds"]
    )
    cells = _grouped(payload)
    methods = payload["methods"]
    lines = [
        f"### {payload['number']}. {payload['title']}",
        "",
        f"Paper: {payload['claim']}",
        "",
        "| | " + " | ".join(METHOD_NAMES.get(m, m) for m in methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for row in payload["rows"]:
        values = [_fmt(*cell_stats(cells.get((row, m), [])), seeds) for m in methods]
        lines.append(f"| {row} | " + " | ".join(values) + " |")
    recs = payload["records"]
    episodes = sorted({r["episodes"] for r in recs})
    steps = sorted({r["steps"] for r in recs})
    datasets = sorted({r["dataset"] for r in recs})
    done, planned = len(recs), payload["planned_records"]
    lines += [
        "",
        f"Success rate (%), mean ± standard error over {seeds} seeds; "
        f"{'/'.join(map(str, episodes)) or '?'} evaluation episodes per seed "
        f"(reset seeds from {scale['eval_seed']}); "
        f"{'/'.join(f'{s:,}' for s in steps) or '?'} gradient steps; preset `{scale['preset']}`; "
        f"datasets {', '.join(f'`{d}`' for d in datasets) or '?'}; "
        f"compute {compute_seconds([payload]) / 60:.1f} min.",
    ]
    if done < planned:
        lines.append(f"**Incomplete: {done} of {planned} planned evaluations have results.**")
    if figure:
        lines += ["", f"![{payload['experiment']}]({figure})"]
    return "\n".join(lines) + "\n"


def _figure(payload: dict[str, Any]) -> bytes:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = _grouped(payload)
    methods, rows = payload["methods"], payload["rows"]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.1 * len(rows) + 2.0), 3.2), dpi=100)
    if payload["plot"] == "lines":
        xs = payload["x_values"]
        for m in methods:
            pts = [(xs[r], *cell_stats(cells.get((r, m), []))) for r in rows if r in xs]
            pts = [p for p in pts if p[3] > 0]
            if pts:
                x, mean, se, _ = map(np.array, zip(*pts, strict=True))
                ax.errorbar(
                    x,
                    100 * mean,
                    yerr=100 * np.nan_to_num(se),
                    marker="o",
                    capsize=3,
                    label=METHOD_NAMES.get(m, m),
                )
        ax.set_xscale("log")
        ax.set_xlabel(payload["x_label"])
    else:
        width = 0.8 / max(len(methods), 1)
        for k, m in enumerate(methods):
            stats = [cell_stats(cells.get((r, m), [])) for r in rows]
            mean = np.array([s[0] for s in stats])
            se = np.nan_to_num(np.array([s[1] for s in stats]))
            pos = np.arange(len(rows)) + (k - (len(methods) - 1) / 2) * width
            ax.bar(
                pos,
                100 * np.nan_to_num(mean),
                width,
                yerr=100 * se,
                capsize=2,
                label=METHOD_NAMES.get(m, m),
            )
        ax.set_xticks(
            np.arange(len(rows)),
            rows,
            rotation=20 if len(rows) > 3 else 0,
            ha="right" if len(rows) > 3 else "center",
            fontsize=8,
        )
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 105)
    ax.set_title(
        f"{payload['number']}. {payload['title']} ({payload['scale']['name']} scale)", fontsize=9
    )
    ax.legend(fontsize=7, frameon=False)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def render(results_dir: str | os.PathLike[str], scale: str) -> dict[str, bytes]:
    """The generated files of a scale (path relative to ``results_dir`` -> content)."""
    import matplotlib

    payloads = load_results(results_dir, scale)
    first = payloads[0]
    env = first.get("environment", {})
    parts = [
        f"_Generated by `laeo reproduce-report --scale {scale}` from `{scale}/*.json`; "
        "do not edit by hand._",
        "",
        f"Scale `{scale}`: {first['scale']['description']}. "
        f"Total compute {compute_seconds(payloads) / 60:.1f} min "
        f"(training each distinct run once, plus every evaluation) on {env.get('cpus', '?')} "
        f"CPU cores / {env.get('device', '?')} (jax {env.get('jax', '?')}).",
        "",
    ]
    files: dict[str, bytes] = {}
    for p in payloads:
        fig_path = f"{scale}/{p['experiment']}.png"
        files[fig_path] = _figure(p)
        parts.append(experiment_table(p, figure=fig_path))
    files[f"{scale}/tables.md"] = "\n".join(parts).encode()
    # Other matplotlib versions draw text slightly differently; the tests read this.
    files[f"{scale}/figures.txt"] = f"matplotlib {matplotlib.__version__}\n".encode()
    return files


def _markers(scale: str) -> tuple[str, str]:
    return f"<!-- results:{scale}:begin -->", f"<!-- results:{scale}:end -->"


def readme_block(readme_text: str, scale: str) -> str | None:
    """The generated block of a README (between the scale's markers), or None."""
    begin, end = _markers(scale)
    if begin not in readme_text or end not in readme_text:
        return None
    return readme_text.split(begin, 1)[1].split(end, 1)[0].strip("\n")


def write_report(results_dir: str | os.PathLike[str], scale: str) -> list[Path]:
    """Write the rendered files and refresh the README block; returns the paths written."""
    root = Path(results_dir)
    written = []
    files = render(root, scale)
    for rel, content in files.items():
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content)
        written.append(path)
    readme = root / "README.md"
    if readme.exists():
        text = readme.read_text()
        begin, end = _markers(scale)
        if begin in text and end in text:
            head, rest = text.split(begin, 1)
            tail = rest.split(end, 1)[1]
            table = files[f"{scale}/tables.md"].decode().strip("\n")
            readme.write_text(f"{head}{begin}\n{table}\n{end}{tail}")
            written.append(readme)
    return written
