"""Training throughput of LAEO, float32 vs bfloat16 matmuls: steps/s, GFLOP/s, fraction of peak.

    python benchmarks/bench_train.py                 # default table (several minutes on 2 cores)
    python benchmarks/bench_train.py --only small-state --seconds 5 --no-jobs

Writes benchmarks/results/bench_train.json (and, from it, the planner's packaged rates
``laeo_algo/experiments/machine_rates.json``: laeo_algo.experiments.rates). Synthetic data (random states / uint8 images with
50-step episodes) so the benchmark needs no dataset; the sampler and every loss term run exactly
as in training.

Every case runs twice, ``compute_dtype="float32"`` (the f32 baseline) and ``"bfloat16"``
(bf16 inputs, f32 accumulation), and the two programs are timed *interleaved* (one call of each
in turn), so a load change on a shared machine hits both alike; the ratio is the median of the
per-round ratios. Each dtype's fraction of peak is against its own peak, both measured in this
process: a 2048^3 f32 ``jnp.dot`` and the same product with bf16 inputs and f32 output
(``preferred_element_type``). ``--jobs`` (on by default) also times two small-state training
seeds run one after the other in this process (``--jobs 1``: one process using every core)
against two worker processes of :func:`laeo_algo.parallel.run_parallel` (``--jobs 2``: one
pinned one-thread process per core), and once more unpinned (XLA thread flags only), and
reports seeds per hour.

The ``fit`` case (in the default run; ``--fit-only`` stores just its ``"fit"`` entry into the
existing JSON) times the path users call: ``laeo_algo.fit`` on a real dataset
(fetch_push_medium_small-v1, built from its recipe on first use), ``--fit-preset`` small
(default) or paper, in f32, bf16 and ``compute_dtype="auto"``, one short fit per dtype in turn
after a compiling warm-up, each timed by the steps/s its training log reports. It prints the
median steps/s per dtype, the bf16/f32 ratio beside the matching synthetic case's, and auto /
max(f32, bf16) (1.0: auto picked the faster). Every JSON entry carries ``machine``
(benchmarks/machine.py: CPU model, JAX device, matmul peaks).

    python benchmarks/bench_train.py --fit-only --seconds 20          # the fit case alone
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from load_note import load_record
from machine import machine_record, matmul_peak

from laeo_algo.agents.base import DataSpec
from laeo_algo.agents.laeo import LAEOAgent
from laeo_algo.parallel import run_parallel
from laeo_algo.registry import get_config
from laeo_algo.sampling import DeviceData
from laeo_algo.train import run_steps

RESULTS = Path(__file__).parent / "results" / "bench_train.json"
DTYPES = ("float32", "bfloat16")

#: name -> (preset, overrides, is_image); each case runs in both DTYPES.
CASES: dict[str, tuple[str, dict[str, Any], bool]] = {
    "paper-state": ("paper", {}, False),
    "small-state": ("small", {}, False),
    # 2 steps per call: a paper image step takes ~1 s on 2 cores, keep the default run short.
    "paper-image-xla": ("paper", {"conv_impl": "xla", "steps_per_call": 2}, True),
    "paper-image-im2col": ("paper", {"conv_impl": "im2col", "steps_per_call": 2}, True),
    "small-image": ("small", {}, True),
}
#: The ``fit`` case: a real dataset through ``laeo_algo.fit`` in each of FIT_DTYPES.
FIT_CASE = "fit"
DEFAULT = ["paper-state", "small-state", "paper-image-im2col", "small-image", FIT_CASE]
FIT_DATASET = "fetch_push_medium_small-v1"
FIT_DTYPES = ("float32", "bfloat16", "auto")
#: The synthetic case with the networks and batch of each ``--fit-preset`` (its state set).
FIT_SYNTHETIC = {"small": "small-state", "paper": "paper-state"}


def synthetic_data(
    is_image: bool,
    episodes: int = 2000,
    horizon: int = 50,
    state_dim: int = 25,
    image: int = 64,
    n_ex: int = 200,
    seed: int = 0,
) -> DeviceData:
    """Random episodes in the laeo_data flat layout, uploaded to the device."""
    rng = np.random.default_rng(seed)
    n_obs = episodes * (horizon + 1)
    lengths = np.full(episodes, horizon, np.int32)
    act_starts = np.arange(episodes, dtype=np.int32) * horizon
    if is_image:
        obs = rng.integers(0, 256, (n_obs, image, image, 3), dtype=np.uint8)
        ex = rng.integers(0, 256, (n_ex, image, image, 3), dtype=np.uint8)
    else:
        obs = rng.standard_normal((n_obs, state_dim), dtype=np.float32)
        ex = rng.standard_normal((n_ex, state_dim), dtype=np.float32)
    return DeviceData(
        obs=jnp.asarray(obs),
        actions=jnp.asarray(rng.uniform(-1, 1, (episodes * horizon, 4)).astype(np.float32)),
        lengths=jnp.asarray(lengths),
        obs_starts=jnp.asarray(act_starts + np.arange(episodes, dtype=np.int32)),
        act_starts=jnp.asarray(act_starts),
        examples=jnp.asarray(ex),
    )


def flops_per_step(agent: LAEOAgent, state: Any, data: DeviceData) -> float:
    """XLA cost analysis of ONE update (not scanned: XLA does not multiply loop bodies)."""
    compiled = jax.jit(agent.update).lower(state, data).compile()
    cost = compiled.cost_analysis()
    if isinstance(cost, list | tuple):
        cost = cost[0]
    return float(cost.get("flops", float("nan")))


class _Runner:
    """One compiled training program (a case in one dtype) and its timed calls."""

    def __init__(self, name: str, dtype: str, data: DeviceData) -> None:
        preset, overrides, _ = CASES[name]
        self.cfg = get_config(preset, **{**overrides, "compute_dtype": dtype})
        self.agent = LAEOAgent(self.cfg, DataSpec.from_data(data))
        self.state = self.agent.init(jax.random.PRNGKey(0))
        self.data, self.n = data, self.cfg.steps_per_call
        self.flops = flops_per_step(self.agent, self.state, data)
        t0 = time.perf_counter()
        self.call()  # compile + first call
        self.compile_s = time.perf_counter() - t0
        self.times: list[float] = []
        self.finite = True

    def call(self) -> float:
        t0 = time.perf_counter()
        self.state, m = run_steps(self.agent, self.state, self.data, self.n)
        jax.block_until_ready(m)
        self.finite = bool(np.isfinite(np.asarray(m["critic_loss"])).all())
        return time.perf_counter() - t0


def bench_case(name: str, seconds: float) -> list[dict[str, Any]]:
    """Both dtypes of a case, timed interleaved for about ``seconds`` each."""
    preset, overrides, is_image = CASES[name]
    data = synthetic_data(is_image)
    runners = [_Runner(name, dt, data) for dt in DTYPES]
    rounds: list[list[float]] = []
    t_end = time.perf_counter() + 2 * seconds
    while time.perf_counter() < t_end or len(rounds) < 3:
        rounds.append([r.call() for r in runners])
    t = np.asarray(rounds)  # (rounds, dtypes) seconds per call
    rows = []
    for j, r in enumerate(runners):
        sps = r.n / float(np.median(t[:, j]))
        rows.append(
            {
                "case": name,
                "dtype": DTYPES[j],
                "preset": preset,
                "overrides": overrides,
                "image": is_image,
                "batch": r.cfg.batch_for(is_image),
                "steps_per_call": r.n,
                "steps_per_s": sps,
                "gflop_per_step": r.flops / 1e9,
                "gflop_per_s": sps * r.flops / 1e9,
                "compile_s": r.compile_s,
                "timed_steps": len(rounds) * r.n,
                "loss_finite": r.finite,
                # median over rounds of (f32 time / this dtype's time), measured side by side
                "speedup_vs_float32": float(np.median(t[:, 0] / t[:, j])),
            }
        )
    return rows


def bench_fit(
    preset: str, seconds: float, dataset: str = FIT_DATASET, chunks: int | None = None
) -> dict[str, Any]:
    """``laeo_algo.fit`` on ``dataset`` (built from its recipe on first use) in f32, bf16 and
    ``"auto"``: the median steps/s the training log reports, per dtype.

    A warm-up fit per dtype compiles its program (jit keeps it: a later fit with the same config
    and data shapes reuses it; "auto" resolves to one of the other two programs). Then rounds of
    one fit per dtype, the order rotated every round, until about ``seconds`` per dtype (at
    least 3 rounds). Each fit runs ``chunks + 1`` jitted calls; its log's steps/s leaves out the
    first call, so what is timed is training as users get it, compilation and set-up excluded.
    """
    import laeo_data
    from laeo_algo import fit
    from laeo_algo.dtype_choice import BF16_MARGIN, choose_compute_dtype, workload_shape

    ds = laeo_data.load(dataset, quiet=True)
    base = get_config(preset)
    cfgs = {dt: base.replace(compute_dtype=dt) for dt in FIT_DTYPES}
    n = base.steps_per_call

    def one(dt: str, k: int) -> tuple[float, str]:
        steps = n * (k + 1)
        agent = fit(ds, cfgs[dt], steps=steps, eval_every=0, progress=False, log_every=steps)
        return float(agent.log.steps_per_second), agent.config.compute_dtype

    t0 = time.perf_counter()
    warm = {dt: one(dt, 1) for dt in FIT_DTYPES}
    warm_s = time.perf_counter() - t0
    if chunks is None:  # each fit's timed part lasts about seconds / 3 at the slowest dtype
        slowest = min(w[0] for w in warm.values())
        chunks = max(2, int(np.ceil(min(seconds / 3, 10.0) * slowest / n)))
    rounds: list[list[float]] = []
    t_end = time.perf_counter() + len(FIT_DTYPES) * seconds
    while time.perf_counter() < t_end or len(rounds) < 3:
        k = len(rounds) % len(FIT_DTYPES)
        order = FIT_DTYPES[k:] + FIT_DTYPES[:k]
        got = {dt: one(dt, chunks)[0] for dt in order}
        rounds.append([got[dt] for dt in FIT_DTYPES])
    sps = np.asarray(rounds)  # (rounds, dtypes) steps/s
    med = {dt: float(np.median(sps[:, j])) for j, dt in enumerate(FIT_DTYPES)}
    choice = choose_compute_dtype(*workload_shape(base), announce=False)
    return {
        "preset": preset,
        "dataset": dataset,
        "steps_per_call": n,
        "batch": base.batch_size,
        "steps_per_fit": n * (chunks + 1),
        "timed_steps_per_fit": n * chunks,
        "rounds": len(rounds),
        "warmup_s": warm_s,
        "steps_per_s": med,
        "steps_per_s_rounds": sps.tolist(),
        # median over rounds of the side-by-side ratio, as the synthetic cases
        "bf16_over_f32": float(np.median(sps[:, 1] / sps[:, 0])),
        "auto_over_best": med["auto"] / max(med["float32"], med["bfloat16"]),
        "auto_dtype": warm["auto"][1],
        "auto_source": choice.source,
        "auto_matmul_ratio": choice.ratio,
        "auto_margin": BF16_MARGIN,
        "synthetic_case": FIT_SYNTHETIC.get(preset),
    }


def synthetic_ratio(rows: list[dict[str, Any]], case: str | None) -> float | None:
    """The bf16/f32 ratio of a synthetic ``case`` among ``rows`` (None: not run)."""
    got = [r["speedup_vs_float32"] for r in rows if r["case"] == case and r["dtype"] != DTYPES[0]]
    return float(got[0]) if got else None


def print_fit(fit: dict[str, Any]) -> None:
    """The fit case's rows (table columns: case, dtype, batch, steps/s, x f32) and its ratios."""
    name = f"fit-{fit['preset']}"
    f32 = fit["steps_per_s"]["float32"]
    for dt, sps in fit["steps_per_s"].items():
        short = {"float32": "f32", "bfloat16": "bf16"}.get(fit["auto_dtype"], "?")
        label = f"auto:{short}" if dt == "auto" else dt
        print(f"{name:<20} {label:<9} {fit['batch']:>5} {sps:>9.2f} {sps / f32:>6.2f}")
    syn = fit.get("synthetic_bf16_over_f32")
    syn_text = f"{syn:.2f}x" if syn is not None else "not run"
    ratio = fit["auto_matmul_ratio"]
    why = f"matmul ratio {ratio:.2f}, {fit['auto_source']}" if ratio else fit["auto_source"]
    print(
        f"fit ({fit['preset']} preset, {fit['dataset']}, {fit['rounds']} rounds): bf16/f32 "
        f"{fit['bf16_over_f32']:.2f}x (synthetic {fit['synthetic_case']}: {syn_text}); auto chose "
        f"{fit['auto_dtype']} ({why}): auto / max(f32, bf16) = {fit['auto_over_best']:.2f}"
    )


def bench_pinned(names: list[str], seconds: float) -> list[dict[str, Any]]:
    """Each case's steps/s in two ``--jobs 2`` workers at once (pinned, one XLA thread each),
    both dtypes: what a reproduction chunk gets per run when two train side by side."""
    rows = []
    for name in names:
        per_worker = run_parallel(bench_case, [(name, seconds), (name, seconds)], jobs=2)
        for j, dtype in enumerate(DTYPES):
            rates = [w[j]["steps_per_s"] for w in per_worker]
            rows.append(
                {
                    "case": name,
                    "dtype": dtype,
                    "workers": len(rates),
                    "steps_per_s_per_worker": rates,
                    "steps_per_s_total": float(sum(rates)),
                }
            )
    return rows


def train_seed(seed: int, steps: int, dtype: str = "float32") -> float:
    """Train one small-state LAEO seed for ``steps`` steps (synthetic data); returns seconds.

    Top level so that :func:`run_parallel` workers can import it.
    """
    t0 = time.perf_counter()
    data = synthetic_data(False, seed=seed)
    cfg = get_config("small", compute_dtype=dtype)
    agent = LAEOAgent(cfg, DataSpec.from_data(data))
    state = agent.init(jax.random.PRNGKey(seed))
    for _ in range(steps // cfg.steps_per_call):
        state, m = run_steps(agent, state, data, cfg.steps_per_call)
    jax.block_until_ready(m)
    return time.perf_counter() - t0


def bench_jobs(steps: int, seeds: int = 2, dtype: str = "float32") -> dict[str, Any]:
    """Seeds per hour of ``seeds`` small-state runs: in this process vs worker processes."""
    out: dict[str, Any] = {
        "steps_per_seed": steps,
        "seeds": seeds,
        "preset": "small",
        "compute_dtype": dtype,
    }
    args = [(s, steps, dtype) for s in range(seeds)]
    for label, jobs, pin in (("jobs1", 1, True), ("jobs2", 2, True), ("jobs2_unpinned", 2, False)):
        t0 = time.perf_counter()
        run_parallel(train_seed, args, jobs, pin=pin)
        wall = time.perf_counter() - t0
        out[label] = {
            "wall_s": wall,
            "seeds_per_hour": seeds * 3600 / wall,
            # one run's rate while the others run beside it, start-up and compilation included
            "steps_per_s_per_run": steps * seeds / wall / min(jobs, seeds),
        }
    out["jobs2_vs_jobs1"] = out["jobs2"]["seeds_per_hour"] / out["jobs1"]["seeds_per_hour"]
    out["unpinned_vs_jobs1"] = (
        out["jobs2_unpinned"]["seeds_per_hour"] / out["jobs1"]["seeds_per_hour"]
    )
    return out


def print_jobs(jobs: dict[str, Any]) -> None:
    print(
        f"\n{jobs['seeds']} small-state seeds x {jobs['steps_per_seed']} steps: "
        f"--jobs 1 {jobs['jobs1']['seeds_per_hour']:.0f} seeds/h, "
        f"--jobs 2 {jobs['jobs2']['seeds_per_hour']:.0f} seeds/h "
        f"({jobs['jobs2_vs_jobs1']:.2f}x), unpinned 2 workers "
        f"{jobs['jobs2_unpinned']['seeds_per_hour']:.0f} seeds/h ({jobs['unpinned_vs_jobs1']:.2f}x)"
    )


def store_entry(path: Path, key: str, entry: dict[str, Any]) -> None:
    """Set one entry (with the load record) of the results JSON, keeping the others."""
    report = json.loads(path.read_text()) if path.exists() else {}
    report[key] = {**entry, **load_record(), "machine": machine_record()}
    path.write_text(json.dumps(report, indent=2))
    print(f"\nwrote the {key} entry of {path}")
    refresh_machine_rates(path)


def refresh_machine_rates(path: Path) -> None:
    """``laeo reproduce --plan``'s packaged machine rates derive from the committed results
    file: rewrite them when that is the file just written (laeo_algo.experiments.rates)."""
    if path.resolve() == RESULTS.resolve():
        from laeo_algo.experiments.rates import write_machine_rates

        print(f"wrote {write_machine_rates()}")


LEARNING_RESULTS = Path(__file__).parent / "results" / "bench_train_learning.json"


def learn_seed(dtype: str, seed: int, steps: int, episodes: int) -> dict[str, Any]:
    """LAEO ``small`` on fetch_push_medium_small in one dtype: loss curve and success rate."""
    import laeo_data
    from laeo_algo import evaluate, fit

    ds = laeo_data.load("fetch_push_medium_small-v1", quiet=True)
    cfg = get_config("small", compute_dtype=dtype)
    agent = fit(ds, cfg, steps=steps, seed=seed, eval_every=0, progress=False)
    env = ds.recover_env()
    try:
        res = evaluate(agent, env, episodes)
    finally:
        env.close()
    return {
        "dtype": dtype,
        "seed": seed,
        "success_rate": res.success_rate,
        "metrics": agent.log.metrics,
        "steps_per_s": agent.log.steps_per_second,
    }


def bench_learning(steps: int, seeds: int, episodes: int, jobs: int) -> dict[str, Any]:
    """bf16 vs f32 LAEO learning on fetch_push_medium_small (same seeds, same data)."""
    import laeo_data

    laeo_data.load("fetch_push_medium_small-v1", quiet=True)  # build once, before the workers
    args = [(dt, s, steps, episodes) for dt in DTYPES for s in range(seeds)]
    runs = run_parallel(learn_seed, args, jobs)
    out: dict[str, Any] = {"steps": steps, "episodes": episodes, "runs": runs}
    for dt in DTYPES:
        rates = [r["success_rate"] for r in runs if r["dtype"] == dt]
        final = [r["metrics"][-1]["critic_loss"] for r in runs if r["dtype"] == dt]
        out[dt] = {
            "success_rates": rates,
            "mean": float(np.mean(rates)),
            "std": float(np.std(rates, ddof=1)) if len(rates) > 1 else 0.0,
            "final_critic_loss": final,
        }
        print(
            f"{dt}: success {out[dt]['mean']:.1%} ± {out[dt]['std']:.1%} (seeds {rates}), "
            f"final critic loss {np.round(final, 3).tolist()}",
            flush=True,
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--only",
        nargs="*",
        choices=[*sorted(CASES), FIT_CASE],
        help=f"cases to run (default: {' '.join(DEFAULT)})",
    )
    ap.add_argument("--seconds", type=float, default=20.0, help="timed seconds per case and dtype")
    ap.add_argument(
        "--jobs-steps",
        type=int,
        default=10_000,
        help="steps per seed of --jobs runs (long enough that start-up and compilation, "
        "single-threaded in a worker, do not dominate)",
    )
    ap.add_argument("--no-jobs", action="store_true", help="skip the --jobs 1 vs 2 measurement")
    ap.add_argument(
        "--jobs-dtype",
        choices=DTYPES,
        default="float32",
        help="compute dtype of the --jobs runs (the cpu reproduction scale uses bfloat16)",
    )
    ap.add_argument(
        "--pinned",
        action="store_true",
        help="instead: each case's steps/s in two pinned one-thread workers at once, stored "
        "into the existing JSON's 'pinned' entry (the rates a reproduction chunk gets)",
    )
    ap.add_argument(
        "--jobs-only",
        action="store_true",
        help="only the --jobs measurement, stored into the existing JSON's 'jobs' entry",
    )
    ap.add_argument(
        "--fit-only",
        action="store_true",
        help=f"only the {FIT_CASE!r} case, stored into the existing JSON's 'fit' entry",
    )
    ap.add_argument(
        "--fit-preset",
        choices=sorted(FIT_SYNTHETIC),
        default="small",
        help=f"preset of the {FIT_CASE!r} case (LAEO on {FIT_DATASET} via laeo_algo.fit)",
    )
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument(
        "--learning",
        action="store_true",
        help="instead: bf16 vs f32 LAEO small on fetch_push_medium_small (success, loss curves)",
    )
    ap.add_argument("--learning-steps", type=int, default=4000)
    ap.add_argument("--learning-seeds", type=int, default=3)
    ap.add_argument("--learning-episodes", type=int, default=30)
    args = ap.parse_args()
    if args.learning:
        res = bench_learning(
            args.learning_steps, args.learning_seeds, args.learning_episodes, jobs=2
        )
        res["load_average"] = os.getloadavg()
        LEARNING_RESULTS.parent.mkdir(parents=True, exist_ok=True)
        LEARNING_RESULTS.write_text(json.dumps(res, indent=1))
        print(f"wrote {LEARNING_RESULTS}")
        return
    if args.pinned:
        names = args.only or ["small-state", "small-image"]
        pinned = bench_pinned(names, args.seconds)
        print(f"{'case':<20} {'dtype':<9} {'steps/s per worker':>22} {'total':>8}")
        for r in pinned:
            per = " + ".join(f"{v:.1f}" for v in r["steps_per_s_per_worker"])
            print(f"{r['case']:<20} {r['dtype']:<9} {per:>22} {r['steps_per_s_total']:>8.1f}")
        store_entry(args.out, "pinned", {"seconds": args.seconds, "rows": pinned})
        return
    if args.jobs_only:
        jobs = bench_jobs(args.jobs_steps, dtype=args.jobs_dtype)
        print_jobs(jobs)
        key = "jobs" if args.jobs_dtype == "float32" else f"jobs_{args.jobs_dtype}"
        store_entry(args.out, key, jobs)
        return
    if args.fit_only:
        fit = bench_fit(args.fit_preset, args.seconds)
        stored = json.loads(args.out.read_text()) if args.out.exists() else {}
        fit["synthetic_bf16_over_f32"] = synthetic_ratio(
            stored.get("cases") or [], fit["synthetic_case"]
        )
        fit["synthetic_from"] = "the stored cases of this file"
        print_fit(fit)
        # One entry per preset: the small one is "fit" (as in the default run), others fit_NAME.
        store_entry(
            args.out, "fit" if args.fit_preset == "small" else f"fit_{args.fit_preset}", fit
        )
        return
    peaks = {dt: matmul_peak(dt) for dt in DTYPES}
    rows = []
    names = args.only or DEFAULT
    for name in names:
        if name == FIT_CASE:
            continue
        rows.extend(bench_case(name, args.seconds))
        for r in rows[-2:]:
            print(
                f"  {name} {r['dtype']}: {r['steps_per_s']:.2f} steps/s "
                f"({r['speedup_vs_float32']:.2f}x f32), {r['gflop_per_step']:.2f} GFLOP/step",
                flush=True,
            )
    for dt in DTYPES:
        peaks[dt] = max(peaks[dt], matmul_peak(dt))
    for r in rows:
        r["fraction_of_peak"] = r["gflop_per_s"] / peaks[r["dtype"]]
    fit = bench_fit(args.fit_preset, args.seconds) if FIT_CASE in names else None
    if fit is not None:
        fit["synthetic_bf16_over_f32"] = synthetic_ratio(rows, fit["synthetic_case"])
        fit["synthetic_from"] = "this run"
    jobs = None if args.no_jobs else bench_jobs(args.jobs_steps, dtype=args.jobs_dtype)
    print(
        f"\nmatmul peaks (2048^3, best of runs): f32 {peaks['float32']:.0f} GFLOP/s, "
        f"bf16-in/f32-out {peaks['bfloat16']:.0f} GFLOP/s; {os.cpu_count()} CPUs, "
        f"{jax.devices()[0].platform}, load average {os.getloadavg()[0]:.1f}"
    )
    header = (
        f"{'case':<20} {'dtype':<9} {'batch':>5} {'steps/s':>9} {'x f32':>6} {'GFLOP/step':>11} "
        f"{'GFLOP/s':>8} {'% peak':>7} {'compile s':>9}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['case']:<20} {r['dtype']:<9} {r['batch']:>5} {r['steps_per_s']:>9.2f} "
            f"{r['speedup_vs_float32']:>6.2f} {r['gflop_per_step']:>11.2f} "
            f"{r['gflop_per_s']:>8.1f} {100 * r['fraction_of_peak']:>6.1f}% {r['compile_s']:>9.1f}"
        )
    if fit is not None:
        print_fit(fit)
    if jobs:
        print_jobs(jobs)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    report = {
        "peak_gflop_per_s": peaks,
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "platform": platform.platform(),
        **load_record(),
        "machine": machine_record(peaks),
        "cases": rows,
        "jobs": jobs,
        **({"fit": fit} if fit is not None else {}),
    }
    args.out.write_text(json.dumps(report, indent=2))
    print(f"\nwrote {args.out}")
    refresh_machine_rates(args.out)


if __name__ == "__main__":
    main()
