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

from laeo_algo.experiments.specs import EXPERIMENTS, SCALES, Comparison
from laeo_algo.stats import SeedStats

METHOD_NAMES = {
    "laeo": "LAEO",
    "oril": "ORIL",
    "purl": "PURL",
    "bc": "BC",
    "gcrl": "GCRL",
    "td3bc_oracle": "TD3+BC (oracle reward)",
    "bc_success": "BC on the succeeding episodes (oracle flags)",
    "laeo_td": "LAEO, TD InfoNCE critic (beyond the paper)",
    "laeo_td_examples": "LAEO, TD InfoNCE critic with example goals (beyond the paper)",
    "laeo_action_neg": "LAEO, swapped-action negatives (beyond the paper)",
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
    """(mean, standard error over seeds, seeds) of per-seed success rates: the
    :class:`~laeo_algo.stats.SeedStats` convention (``nan`` s.e. for one seed); ``(nan, nan, 0)``
    for no record."""
    if not records:
        return float("nan"), float("nan"), 0
    s = SeedStats.of([r["success_rate"] for r in records])
    return s.mean, s.stderr, s.n


def _grouped(payload: dict[str, Any]) -> dict[tuple[str, str], list[dict[str, Any]]]:
    cells: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for rec in payload["records"]:
        cells.setdefault((rec["row"], rec["method"]), []).append(rec)
    return cells


def _fmt(mean: float, se: float, n: int, planned: int) -> str:
    if n == 0:
        return "—"
    text = f"{100 * mean:.1f}" + (f" ± {100 * se:.1f}" if np.isfinite(se) else "")
    return text if n == planned else f"{text} ({n} seed{'' if n == 1 else 's'})"


def curve_means(records: list[dict[str, Any]]) -> list[tuple[int, float, float, int]]:
    """(steps, mean, standard error, seeds) of the records' learning curves at every step that
    some record's curve has, in step order; empty if none has a curve."""
    by_step: dict[int, list[float]] = {}
    for rec in records:
        for point in rec.get("curve") or []:
            by_step.setdefault(int(point["steps"]), []).append(float(point["success_rate"]))
    out = []
    for step in sorted(by_step):
        mean, se, n = cell_stats([{"success_rate": v} for v in by_step[step]])
        out.append((step, mean, se, n))
    return out


def curve_flat(records: list[dict[str, Any]]) -> bool | None:
    """Whether the mean learning curve over seeds is flat over its last quarter: the success
    at the last point differs from the one at 75% of the steps by at most 2 standard errors of
    the last point (identical values count as flat). ``None``: the records carry no curve."""
    points = curve_means(records)
    if not points:
        return None
    last_step, last, se, n = points[-1]
    _, at_75, _, _ = min(points, key=lambda p: abs(p[0] - 0.75 * last_step))
    if n < 2:
        return False
    return bool(abs(last - at_75) <= 2 * se)


def verdict(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> tuple[str, str]:
    """(verdict, why) of the claim "a succeeds more often than b", by the rule of
    docs/results/README.md: "holds" or "fails" needs a difference of final success rates
    larger than 2 standard errors of the difference and both curves flat over their last
    quarter; anything else is "not resolved"."""
    (ma, sa, na), (mb, sb, nb) = cell_stats(a), cell_stats(b)
    if na == 0 or nb == 0:
        return "not resolved", "not run yet"
    if na < 2 or nb < 2:
        return "not resolved", "fewer than 2 seeds"
    diff, se_diff = ma - mb, float(np.hypot(sa, sb))
    moving = [side for side, recs in (("a", a), ("b", b)) if curve_flat(recs) is False]
    if abs(diff) <= 2 * se_diff:
        return "not resolved", "difference within 2 s.e."
    if moving:
        return "not resolved", "still moving: " + " and ".join(moving)
    return ("holds" if diff > 0 else "fails"), ""


def _normalised(dataset: str, mean: float) -> str:
    from laeo_data import normalized_score

    try:
        return f"{normalized_score(dataset, mean):.0f}"
    except (KeyError, ValueError, FileNotFoundError, AttributeError):
        return "—"


def claims_table(payloads: list[dict[str, Any]]) -> str:
    """The paper's claims point by point: both sides' final success (mean ± s.e. over seeds),
    the dataset cards' normalised scores, the difference, whether each curve is flat over its
    last quarter, and the verdict."""
    lines = [
        "| # | claim: A above B | A | B | A − B (± s.e.) | normalised A / B | flat A / B | verdict |",
        "|---|---|---|---|---|---|---|---|",
    ]
    flat_text = {True: "yes", False: "no", None: "n/a"}
    for p in payloads:
        cells, planned = _grouped(p), _planned_cells(p)
        for c in EXPERIMENTS[p["experiment"]].comparisons(p["rows"]):
            a, b = cells.get((c.row_a, c.method_a), []), cells.get((c.row_b, c.method_b), [])
            if not a and not b:
                continue
            (ma, sa, na), (mb, sb, nb) = cell_stats(a), cell_stats(b)
            diff = (
                f"{100 * (ma - mb):+.1f} ± {100 * float(np.hypot(sa, sb)):.1f}"
                if na > 1 and nb > 1
                else "—"
            )
            # The dataset cards' references hold for the dataset's own env only.
            norm = " / ".join(
                _normalised(recs[0]["dataset"], m)
                if recs and recs[0].get("eval") == "default"
                else "—"
                for recs, m in ((a, ma), (b, mb))
            )
            flats = " / ".join(flat_text[curve_flat(r)] if r else "—" for r in (a, b))
            word, why = verdict(a, b)
            absent = [
                (r, m)
                for recs, r, m in ((a, c.row_a, c.method_a), (b, c.row_b, c.method_b))
                if not recs
            ]
            if planned is not None and any(cell not in planned for cell in absent):
                why = "not in this scale's runs"
            lines.append(
                f"| {p['number']} | {_side(c, 'a')} above {_side(c, 'b')} | "
                f"{_fmt(ma, sa, na, na)} | {_fmt(mb, sb, nb, nb)} | {diff} | {norm} | {flats} | "
                f"**{word}**{f' ({why})' if why else ''} |"
            )
    return "\n".join(lines) + "\n"


def _claim_label(payload: dict[str, Any]) -> str:
    """The claim's label: "Paper" for the paper's claims, "Rule" for a study's own (files
    written before the field existed take it from the experiment's spec)."""
    exp = EXPERIMENTS.get(payload["experiment"])
    return payload.get("claim_label") or (exp.claim_label if exp else "Paper")


def _planned_cells(payload: dict[str, Any]) -> set[tuple[str, str]] | None:
    """(row, method) of every run the payload's scale plans; ``None`` for a scale this code
    does not define."""
    scale = SCALES.get(payload["scale"]["name"])
    if scale is None:
        return None
    return {(cell.group, cell.label) for cell in EXPERIMENTS[payload["experiment"]].cells(scale)}


def _side(c: Comparison, side: str) -> str:
    row, method = (c.row_a, c.method_a) if side == "a" else (c.row_b, c.method_b)
    return f"{METHOD_NAMES.get(method, method)} ({row})"


def compute_seconds(payloads: list[dict[str, Any]]) -> float:
    """Training (once per distinct run) plus evaluation time of every record."""
    train: dict[str, float] = {}
    evals: dict[str, float] = {}
    for p in payloads:
        for rec in p["records"]:
            train[rec["fit_key"]] = rec["train_seconds"]
            evals[rec["key"]] = rec["eval_seconds"]
    return sum(train.values()) + sum(evals.values())


def experiment_table(
    payload: dict[str, Any], figure: str | None = None, curves: str | None = None
) -> str:
    """Markdown section of one experiment: claim, table, settings, figure links."""
    scale = payload["scale"]
    seeds = len(
        scale["multitask_seeds"] if payload["experiment"] == "multitask" else scale["seeds"]
    )
    # Rows may plan different seeds (image rows fewer); older files name none.
    row_seeds = {row: payload.get("row_seeds", {}).get(row, seeds) for row in payload["rows"]}
    counts = sorted(set(row_seeds.values()))
    seeds_text = "/".join(map(str, counts)) if counts else str(seeds)
    cells = _grouped(payload)
    methods = payload["methods"]
    lines = [
        f"### {payload['number']}. {payload['title']}",
        "",
        f"{_claim_label(payload)}: {payload['claim']}",
        "",
        "| | " + " | ".join(METHOD_NAMES.get(m, m) for m in methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for row in payload["rows"]:
        values = [_fmt(*cell_stats(cells.get((row, m), [])), row_seeds[row]) for m in methods]
        lines.append(f"| {row} | " + " | ".join(values) + " |")
    recs = payload["records"]
    episodes = sorted({r["episodes"] for r in recs})
    steps = sorted({r["steps"] for r in recs})
    datasets = sorted({r["dataset"] for r in recs})
    done, planned = len(recs), payload["planned_records"]
    lines += [
        "",
        f"Success rate (%), mean ± standard error over {seeds_text} seeds; "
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
    if curves:
        lines += ["", f"![{payload['experiment']} learning curves]({curves})"]
    return "\n".join(lines) + "\n"


def _png(fig: Any) -> bytes:
    """A figure's PNG bytes (no software tag, so the bytes depend on the plot only); closes it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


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
    if ax.get_legend_handles_labels()[0]:  # no results yet: no legend
        ax.legend(fontsize=7, frameon=False)
    return _png(fig)


def _curves_figure(payload: dict[str, Any]) -> bytes | None:
    """Learning curves: one panel per row, each method's mean success over seeds (± s.e.)
    against gradient steps; ``None`` if no record carries a curve."""
    cells = _grouped(payload)
    rows = [
        r
        for r in payload["rows"]
        if any(curve_means(cells.get((r, m), [])) for m in payload["methods"])
    ]
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(len(rows), 3)
    nrows = -(-len(rows) // cols)
    fig, axes = plt.subplots(
        nrows, cols, figsize=(3.2 * cols, 2.5 * nrows), dpi=100, squeeze=False, sharey=True
    )
    for ax, row in zip(axes.flat, rows, strict=False):
        for m in payload["methods"]:
            points = curve_means(cells.get((row, m), []))
            if not points:
                continue
            steps, mean, se, _ = map(np.array, zip(*points, strict=True))
            ax.errorbar(
                steps,
                100 * mean,
                yerr=100 * np.nan_to_num(se),
                marker="o",
                markersize=3,
                capsize=2,
                label=METHOD_NAMES.get(m, m),
            )
        ax.set_title(row, fontsize=8)
        ax.set_ylim(0, 105)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("gradient steps", fontsize=7)
    for ax in axes.flat[len(rows) :]:
        ax.set_visible(False)
    axes[0][0].set_ylabel("success rate (%)", fontsize=7)
    axes[0][0].legend(fontsize=6, frameon=False)
    fig.suptitle(
        f"{payload['number']}. {payload['title']}: learning curves "
        f"({payload['scale']['name']} scale)",
        fontsize=8,
    )
    return _png(fig)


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
        curves = _curves_figure(p)
        curves_path = f"{scale}/{p['experiment']}_curves.png" if curves else None
        if curves:
            files[curves_path] = curves
        parts.append(experiment_table(p, figure=fig_path, curves=curves_path))
    parts += [
        "### The claims, point by point",
        "",
        "Final success (%), mean ± s.e. over seeds; normalised: "
        "`100 · (success − random) / (expert − random)` with the dataset card's reference "
        "scores (its own env only); flat: the curve's last point within 2 s.e. of its 75% "
        "point. Verdicts by the rule above: **holds** / **fails** needs |A − B| > 2 s.e. of "
        "the difference and both curves flat; otherwise **not resolved** at this scale.",
        "",
        claims_table(payloads),
    ]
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
