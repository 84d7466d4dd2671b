"""Load time, file size and peak memory of the laeo dataset format (v1), against Minari.

One command: ``python benchmarks/bench_load.py`` (``--quick`` for a smaller run). Prints a table
and writes ``benchmarks/results/bench_load.json``.

1. Load time of a 200k-transition state dataset (4,000 episodes x 50 steps, 25-D observations,
   synthetic smooth trajectories) with ``laeo_data.load`` vs Minari's loader on the same data
   (``minari.load_dataset`` + iterating the episodes into flat arrays), same run, same disk.
2. File size vs raw bytes, for that state set and for an image set (64x64x3 frames rendered from
   gymnasium-robotics FetchPush when MuJoCo rendering works here, else synthetic frames; the
   JSON says which).
3. Peak memory (``ru_maxrss`` of a fresh subprocess per mode) of loading an image dataset and
   sampling random minibatches in eager, chunked and mmap mode.

``python benchmarks/bench_load.py --memory-1x`` runs only a 4th part, written to
``benchmarks/results/bench_load_1x_memory.json``: a 1x-sized image set (1.6 M synthetic 64x64x3
frames, streamed into the file with ``DatasetWriter``, never all in RAM; about 20 GB of disk for
the uncompressed mmap cache, ``--frames`` scales it) is loaded with ``lazy="mmap"`` and sampled
the way a hindsight learner samples (a random ``(s_t, s_t+k)`` pair of frames per row), in a
fresh subprocess: peak RSS (VmHWM), private (anonymous) and file-backed resident memory, for
plain sampling, with the mapped pages released after each batch (``MADV_DONTNEED``),
and with the rows read from the cache file by ``os.preadv`` (nothing mapped).
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from machine import machine_record

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "bench_load.json"
RESULTS_1X = HERE / "results" / "bench_load_1x_memory.json"


def dir_size(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def make_state_split(episodes: int, steps: int, obs_dim: int, seed: int):
    from laeo_data.dataset import Split

    rng = np.random.default_rng(seed)
    # Smooth trajectories (random walks from random starts) compress like real states do.
    start = rng.normal(0, 1, (episodes, 1, obs_dim))
    walk = np.cumsum(rng.normal(0, 0.01, (episodes, steps + 1, obs_dim)), axis=1)
    obs = (start + walk).astype(np.float32).reshape(-1, obs_dim)
    return Split(
        observations=obs,
        actions=np.clip(rng.normal(0, 0.5, (episodes * steps, 4)), -1, 1).astype(np.float32),
        success=rng.random(episodes * (steps + 1)) < 0.1,
        lengths=np.full(episodes, steps),
        reset_seeds=np.arange(episodes),
        policy_params=rng.random((episodes, 2)),
        policy_param_names=("noise", "eps"),
    )


def render_frames(episodes: int) -> tuple[np.ndarray, str]:
    """(frames, source): real 64x64 FetchPush renders if possible, else synthetic frames."""
    try:
        os.environ.setdefault("MUJOCO_GL", "egl")
        import gymnasium as gym
        import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        env = gym.make("FetchPush-v4", render_mode="rgb_array", width=64, height=64)
        frames = []
        for ep in range(episodes):
            env.reset(seed=ep)
            for _ in range(51):
                frames.append(env.render())
                env.step(env.action_space.sample())
        env.close()
        return np.stack(frames).astype(np.uint8), "gymnasium-robotics FetchPush-v4 renders"
    except Exception as err:  # no GL here: synthetic scene (gradient + moving block)
        print(f"(rendering unavailable: {err}; using synthetic frames)", file=sys.stderr)
        n = episodes * 51
        yy, xx = np.mgrid[0:64, 0:64]
        bg = np.stack([yy * 2, xx * 3, np.full((64, 64), 120)], -1).astype(np.uint8)
        frames = np.repeat(bg[None], n, 0)
        for i in range(n):
            x = (i * 2) % 50
            frames[i, 20:30, x : x + 10] = [200, 30, 30]
        return frames, "synthetic frames (no GL available)"


def image_split(frames: np.ndarray, episodes: int):
    """An image split of ``episodes`` x 50 steps built by cycling the rendered episodes."""
    from laeo_data.dataset import Split

    per = 51
    src_eps = len(frames) // per
    order = np.arange(episodes) % src_eps
    rows = (order[:, None] * per + np.arange(per)[None]).reshape(-1)
    n = episodes * per
    rng = np.random.default_rng(0)
    return Split(
        observations=rng.normal(size=(n, 10)).astype(np.float32),
        actions=rng.uniform(-1, 1, (episodes * 50, 4)).astype(np.float32),
        success=np.zeros(n, bool),
        lengths=np.full(episodes, 50),
        images=frames[rows],
    )


def minari_load_to_arrays(dataset_id: str) -> dict[str, np.ndarray]:
    import minari

    ds = minari.load_dataset(dataset_id)
    obs, act, rew, term, trunc = [], [], [], [], []
    for ep in ds.iterate_episodes():
        obs.append(ep.observations)
        act.append(ep.actions)
        rew.append(ep.rewards)
        term.append(ep.terminations)
        trunc.append(ep.truncations)
    return {
        k: np.concatenate(v)
        for k, v in dict(obs=obs, act=act, rew=rew, term=term, trunc=trunc).items()
    }


def timed(fn, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times), times


def proc_status(pid: int | str = "self") -> dict[str, float]:
    """Memory of a process in MB from ``/proc/PID/status``: VmHWM (peak RSS of this process
    image; ``ru_maxrss`` would do, but Linux carries the parent's peak over fork+exec into it,
    and the parent holds the benchmark data), VmRSS, RssAnon and RssFile. The child scripts
    below run this same function (:data:`_PRELUDE`)."""
    out = {}
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            key, _, value = line.partition(":")
            if key in ("VmHWM", "VmRSS", "RssAnon", "RssFile"):
                out[key] = int(value.split()[0]) / 1024
    return out


#: Source every child script starts with: :func:`proc_status`.
_PRELUDE = inspect.getsource(proc_status)


_CHILD = (
    _PRELUDE
    + r"""
import json, resource, sys, time
import numpy as np
import laeo_data


path, mode, batches, batch = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
base = proc_status()["VmHWM"]
t = time.perf_counter()
ds = laeo_data.load(path, lazy=mode, quiet=True, sim_state=False)
load_s = time.perf_counter() - t
rng = np.random.default_rng(0)
images = ds.train.images
t = time.perf_counter()
peak_anon = proc_status()["RssAnon"]
for _ in range(batches):
    idx = rng.integers(0, len(images), batch)
    x = images[idx]
    assert x.shape == (batch, *images.shape[1:])
    peak_anon = max(peak_anon, proc_status()["RssAnon"])
sample_s = (time.perf_counter() - t) / batches
end = proc_status()
print(json.dumps(dict(mode=mode, load_s=load_s, sample_batch_s=sample_s,
                      peak_rss_mb=end["VmHWM"], import_rss_mb=base,
                      end_rss_anon_mb=end["RssAnon"], end_rss_file_mb=end["RssFile"],
                      peak_anon_after_load_mb=peak_anon,
                      ru_maxrss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      lazy_mode=ds.metadata["lazy_mode"])))
"""
)


def measure_memory(path: Path, mode: str, batches: int, batch: int) -> dict:
    env = dict(os.environ)
    if mode == "mmap":  # first call builds the cache; measure a second, steady-state call
        subprocess.run(
            [sys.executable, "-c", _CHILD, str(path), mode, "1", "1"],
            env=env,
            check=True,
            capture_output=True,
        )
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(path), mode, str(batches), str(batch)],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


_CHILD_1X = (
    _PRELUDE
    + r"""
import json, mmap, os, sys, time
import numpy as np
import laeo_data


path, steps, batch, release = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
t = time.perf_counter()
ds = laeo_data.load(path, lazy="mmap", quiet=True, sim_state=False)
load_s = time.perf_counter() - t
after_load = proc_status()
split = ds.train
images, lengths, starts = split.images, np.asarray(split.lengths), np.asarray(split.obs_starts)
rng = np.random.default_rng(0)
fd = os.open(images.filename, os.O_RDONLY)
offset, row_bytes = images.offset, int(np.prod(images.shape[1:]))
peak = dict(after_load)
t = time.perf_counter()
for step in range(steps):
    # A hindsight batch: episode by length, a start step t, a future step t + k (k >= 1).
    ep = rng.integers(0, len(lengths), batch)
    t0 = rng.integers(0, lengths[ep])
    k = 1 + rng.geometric(0.01, batch) % (lengths[ep] - t0)
    rows = np.concatenate([starts[ep] + t0, starts[ep] + t0 + k])
    if release < 0:  # read the rows from the cache file, nothing mapped
        pixels = np.empty((len(rows), *images.shape[1:]), dtype=np.uint8)
        flat = pixels.reshape(len(rows), -1)
        for i, row in enumerate(rows):
            os.preadv(fd, [flat[i]], offset + int(row) * row_bytes)
    else:
        pixels = images[rows]
    obs = pixels[:batch].astype(np.float32) / 255.0
    future = pixels[batch:].astype(np.float32) / 255.0
    assert obs.shape == future.shape == (batch, 64, 64, 3)
    if release > 0 and (step + 1) % release == 0:
        images._mmap.madvise(mmap.MADV_DONTNEED)  # drop this process's mapped pages
    now = proc_status()
    for key in ("RssAnon", "RssFile", "VmRSS"):
        peak[key] = max(peak[key], now[key])
step_s = (time.perf_counter() - t) / steps
end = proc_status()
print(json.dumps(dict(frames=int(len(images)), load_s=load_s, step_ms=1e3 * step_s,
                      batch_rows=batch, steps=steps, release_every=release,
                      peak_rss_mb=end["VmHWM"], after_load_rss_mb=after_load["VmRSS"],
                      peak_anon_mb=peak["RssAnon"], peak_file_mb=peak["RssFile"],
                      lazy_mode=ds.metadata["lazy_mode"])))
"""
)


_CHILD_FIT = (
    _PRELUDE
    + r"""
import json, sys, time
import laeo_algo, laeo_data


path, steps = sys.argv[1], int(sys.argv[2])
ds = laeo_data.load(path, lazy="mmap", quiet=True, sim_state=False)
after_load = proc_status()
t = time.perf_counter()
agent = laeo_algo.fit(ds, "small", steps=steps, eval_every=0, progress=False)
fit_s = time.perf_counter() - t
end = proc_status()
print(json.dumps(dict(frames=int(len(ds.train.images)), steps=steps, fit_s=fit_s,
                      steps_per_s=agent.log.steps_per_second, lazy_mode=ds.metadata["lazy_mode"],
                      peak_rss_mb=end["VmHWM"], after_load_rss_mb=after_load["VmRSS"],
                      end_anon_mb=end["RssAnon"], end_file_mb=end["RssFile"])))
"""
)

#: The fit child is killed above this RSS (MB), so a regression cannot take the machine down.
FIT_RSS_LIMIT_MB = 8_000


def _fit_from_mmap(path: Path, steps: int) -> dict:
    """LAEO ``small`` trained ``steps`` steps from the mmap cache, in a child whose RSS is
    watched (peak sampled every 0.2 s besides the child's own VmHWM)."""
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD_FIT, str(path), str(steps)],
        stdout=subprocess.PIPE,
        text=True,
    )
    peak = 0.0
    while child.poll() is None:
        with contextlib.suppress(OSError, KeyError):
            peak = max(peak, proc_status(child.pid)["VmHWM"])
        if peak > FIT_RSS_LIMIT_MB:
            child.kill()
            child.wait()
            return {"killed_above_mb": FIT_RSS_LIMIT_MB, "peak_rss_mb": peak}
        time.sleep(0.2)
    out, _ = child.communicate()
    if child.returncode:
        raise SystemExit(f"the fit child failed with exit code {child.returncode}")
    return json.loads(out.strip().splitlines()[-1])


def synthetic_episodes(first: int, episodes: int):
    """``episodes`` synthetic image episodes (50 steps, 51 frames), distinct frames: a gradient
    background, a block that moves with the step, the episode index in a corner."""
    from laeo_data.dataset import Split

    per = 51
    # Flat regions (floor, table) as in a rendered scene, so the file compresses like one.
    bg = np.full((64, 64, 3), (120, 120, 130), dtype=np.uint8)
    bg[32:] = (150, 100, 60)
    frames = np.repeat(bg[None], episodes * per, 0)
    step = np.tile(np.arange(per), episodes)
    for s in range(per):
        x = (s * 2 + first) % 50
        frames[step == s, 20:30, x : x + 10] = (200, 30, 30)
    ids = np.repeat(np.arange(first, first + episodes), per)
    frames[:, 0, 0, 0] = ids % 256
    frames[:, 0, 1, 0] = (ids // 256) % 256
    frames[:, 0, 2, 0] = step
    n = episodes * per
    rng = np.random.default_rng(first)
    return Split(
        observations=rng.normal(size=(n, 10)).astype(np.float32),
        actions=rng.uniform(-1, 1, (episodes * 50, 4)).astype(np.float32),
        success=np.zeros(n, bool),
        lengths=np.full(episodes, 50),
        images=frames,
    )


def memory_1x(
    work: Path, frames: int, steps: int, batch: int, out: Path, fit_steps: int = 200
) -> None:
    """Part 4: peak memory of sampling from the mmap cache of a 1x-sized image set."""
    import shutil

    from laeo_data.dataset import SuccessExamples
    from laeo_data.format import DatasetWriter

    episodes = max(1, frames // 51)
    need = episodes * 51 * 64 * 64 * 3
    free = shutil.disk_usage(work).free
    if free < 1.2 * need:
        raise SystemExit(
            f"{work} has {free / 1e9:.0f} GB free; the mmap cache needs {need / 1e9:.0f} GB: "
            "pass a smaller --frames or another --workdir"
        )
    path = work / "bench_image_1x-v1.h5"
    t = time.perf_counter()
    # lzf: the synthetic frames compress well either way, and it spares the shared CPU.
    with DatasetWriter(path, metadata={"env_id": None}, compression="lzf") as writer:
        for first in range(0, episodes, 1000):
            writer.append("train", synthetic_episodes(first, min(1000, episodes - first)))
        ex = synthetic_episodes(0, 4)
        writer.set_success_examples(
            SuccessExamples(ex.observations[:200], images=ex.images[:200]), judged_by="synthetic"
        )  # leaving the block commits the file
    write_s = time.perf_counter() - t
    # The first mmap load writes the uncompressed cache; its process is measured too.
    t = time.perf_counter()
    build = subprocess.Popen(
        [sys.executable, "-c", _CHILD_1X, str(path), "1", "1", "0"], stdout=subprocess.PIPE
    )
    peak_build = 0.0
    while build.poll() is None:
        with contextlib.suppress(OSError):
            peak_build = max(peak_build, proc_status(build.pid)["VmHWM"])
        time.sleep(0.5)
    build.communicate()
    cache_s = time.perf_counter() - t
    runs = {}
    for release in (0, 1, -1):
        res = subprocess.run(
            [sys.executable, "-c", _CHILD_1X, str(path), str(steps), str(batch), str(release)],
            check=True,
            capture_output=True,
            text=True,
        )
        name = {0: "mmap", 1: "mmap, released each batch", -1: "pread from the cache"}[release]
        runs[name] = json.loads(res.stdout.strip().splitlines()[-1])
    fit = _fit_from_mmap(path, fit_steps) if fit_steps > 0 else None
    cache_files = list(work.glob(f"{path.name}.*.npy"))
    result = {
        "frames": episodes * 51,
        "episodes": episodes,
        "image_bytes": need,
        "file_bytes": path.stat().st_size,
        "cache_bytes": sum(f.stat().st_size for f in cache_files),
        "write_s": write_s,
        "cache_build_s": cache_s,
        "cache_build_peak_rss_mb_sampled": peak_build,
        "sampling": runs,
        "fit_small_from_mmap": fit,
        "machine": {
            "cpus": os.cpu_count(),
            "ram_gb": os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 1e9,
            **machine_record(),
        },
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(
        f"1x-sized image set: {result['frames']:,} frames ({need / 1e9:.1f} GB of pixels), "
        f"file {result['file_bytes'] / 1e9:.2f} GB (lzf), write {write_s:.0f} s, mmap cache "
        f"{result['cache_bytes'] / 1e9:.1f} GB built in {cache_s:.0f} s "
        f"(that process's peak RSS about {peak_build:.0f} MB)"
    )
    print(f"  sampling {steps} hindsight batches of {batch} rows (2 frames a row):")
    print(
        f"  {'':27s}{'after load MB':>14s}{'peak RSS MB':>12s}{'peak anon MB':>13s}"
        f"{'peak file MB':>13s}{'ms/batch':>9s}"
    )
    for name, r in runs.items():
        print(
            f"  {name:27s}{r['after_load_rss_mb']:14.0f}{r['peak_rss_mb']:12.0f}"
            f"{r['peak_anon_mb']:13.0f}"
            f"{r['peak_file_mb']:13.0f}{r['step_ms']:9.1f}"
        )
    if fit is not None:
        print(
            f"  laeo_algo.fit (small, {fit_steps} steps) from the mmap cache: peak RSS "
            f"{fit['peak_rss_mb']:.0f} MB"
            + (f", {fit['steps_per_s']:.1f} steps/s" if "steps_per_s" in fit else " (killed)")
        )
    for f in [path, *cache_files]:
        f.unlink(missing_ok=True)
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes (a smoke test)")
    parser.add_argument("--workdir", type=Path, default=None, help="where to put the files")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--print-only",
        action="store_true",
        help="print the table of the last results JSON and exit",
    )
    parser.add_argument("--memory-1x", action="store_true", help="run only part 4 (see above)")
    parser.add_argument("--frames", type=int, default=31_271 * 51, help="part 4: frames")
    parser.add_argument("--steps", type=int, default=1000, help="part 4: sampled batches")
    parser.add_argument("--batch", type=int, default=256, help="part 4: rows per batch")
    parser.add_argument(
        "--fit-steps", type=int, default=200, help="part 4: LAEO small steps from the cache"
    )
    args = parser.parse_args()
    if args.memory_1x:
        work = Path(args.workdir or tempfile.mkdtemp(prefix="laeo_bench_1x_"))
        work.mkdir(parents=True, exist_ok=True)
        memory_1x(work, args.frames, args.steps, args.batch, RESULTS_1X, args.fit_steps)
        return
    if args.print_only:
        print_table(json.loads(RESULTS.read_text()))
        return

    import laeo_data
    from laeo_data import format as fmt
    from laeo_data.dataset import SuccessExamples
    from laeo_data.minari_io import export_minari

    episodes = 400 if args.quick else 4000
    image_episodes = 200 if args.quick else 2000
    work = Path(args.workdir or tempfile.mkdtemp(prefix="laeo_bench_"))
    work.mkdir(parents=True, exist_ok=True)
    os.environ["MINARI_DATASETS_PATH"] = str(work / "minari")
    results: dict = {"machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]}}

    # ---- 1. state dataset: laeo vs Minari --------------------------------------------------
    split = make_state_split(episodes, 50, 25, seed=0)
    examples = SuccessExamples(split.observations[np.flatnonzero(split.success)[:200]])
    raw_state = sum(
        a.nbytes
        for a in (
            split.observations,
            split.actions,
            split.success,
            split.reset_seeds,
            split.policy_params,
        )
    )
    state_path = work / "bench_state-v1.h5"
    t = time.perf_counter()
    laeo_data.write_dataset(
        state_path, train=split, success_examples=examples, metadata={"env_id": "LAEO/FetchPush-v0"}
    )
    write_s = time.perf_counter() - t
    ours = laeo_data.load(state_path, quiet=True)
    load_s, load_all = timed(lambda: laeo_data.load(state_path, quiet=True), args.repeats)
    t = time.perf_counter()
    export_minari(ours, "bench/state-v0")
    minari_write_s = time.perf_counter() - t
    minari_dir = work / "minari" / "bench" / "state-v0"
    arrays = minari_load_to_arrays("bench/state-v0")
    assert np.array_equal(arrays["obs"].reshape(-1, 25), ours.train.observations)
    minari_s, minari_all = timed(
        lambda: minari_load_to_arrays("bench/state-v0"), max(1, args.repeats)
    )
    verify_s, _ = timed(lambda: laeo_data.verify(state_path), 1)
    uncompressed = work / "bench_state_raw-v1.h5"
    laeo_data.write_dataset(uncompressed, train=split, success_examples=examples, compression=None)
    results["state"] = {
        "episodes": episodes,
        "transitions": int(split.num_transitions),
        "obs_dim": 25,
        "raw_bytes": raw_state,
        "file_bytes": state_path.stat().st_size,
        "file_bytes_uncompressed": uncompressed.stat().st_size,
        "minari_bytes": dir_size(minari_dir),
        "laeo_write_s": write_s,
        "laeo_load_s": load_s,
        "laeo_load_all_s": load_all,
        "laeo_verify_s": verify_s,
        "minari_write_s": minari_write_s,
        "minari_load_s": minari_s,
        "minari_load_all_s": minari_all,
        "speedup": minari_s / load_s,
    }

    # ---- 2. image dataset: size ----------------------------------------------------------
    frames, source = render_frames(10 if args.quick else 20)
    isplit = image_split(frames, image_episodes)
    iex = SuccessExamples(isplit.observations[:200], images=isplit.images[:200])
    image_path = work / "bench_image-v1.h5"
    t = time.perf_counter()
    laeo_data.write_dataset(image_path, train=isplit, success_examples=iex)
    image_write_s = time.perf_counter() - t
    sizes = {}
    small = image_split(frames, 40)
    for comp in ("gzip", "lzf", None):
        p = work / f"bench_image_small_{comp}-v1.h5"
        t = time.perf_counter()
        laeo_data.write_dataset(
            p,
            train=small,
            success_examples=SuccessExamples(small.observations[:10], images=small.images[:10]),
            compression=comp,
        )
        w = time.perf_counter() - t
        r, _ = timed(lambda p=p: laeo_data.load(p, lazy=False, quiet=True), args.repeats)
        sizes[str(comp)] = {"file_bytes": p.stat().st_size, "write_s": w, "load_s": r}
    raw_images = int(isplit.images.nbytes)
    results["images"] = {
        "source": source,
        "episodes": image_episodes,
        "frames": len(isplit.images),
        "raw_image_bytes": raw_images,
        "file_bytes": image_path.stat().st_size,
        "write_s": image_write_s,
        "small_set_raw_image_bytes": int(small.images.nbytes),
        "small_set_by_compression": sizes,
    }
    del isplit, small, frames

    # ---- 3. peak memory eager vs lazy --------------------------------------------------------
    mem = {}
    for mode in ("eager", "chunked", "mmap"):
        mem[mode] = measure_memory(image_path, mode, batches=20, batch=256)
    results["memory"] = mem
    results["workdir"] = str(work)
    fmt_version = fmt.FORMAT_VERSION
    results["format_version"] = fmt_version
    results["machine"] = machine_record()

    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=1))
    print_table(results)
    print(f"\nwrote {RESULTS}")


def print_table(r: dict) -> None:
    s, im, mem = r["state"], r["images"], r["memory"]
    mb = 1e6
    print(f"\nState dataset: {s['episodes']} episodes, {s['transitions']} transitions, 25-D obs")
    print(f"  {'':28s}{'laeo v1':>12s}{'Minari':>12s}")
    print(
        f"  {'load into arrays (s)':28s}{s['laeo_load_s']:12.3f}{s['minari_load_s']:12.3f}"
        f"   ({s['speedup']:.0f}x faster)"
    )
    print(f"  {'write (s)':28s}{s['laeo_write_s']:12.3f}{s['minari_write_s']:12.3f}")
    print(
        f"  {'size on disk (MB)':28s}{s['file_bytes'] / mb:12.1f}{s['minari_bytes'] / mb:12.1f}"
        f"   raw arrays {s['raw_bytes'] / mb:.1f} MB, uncompressed file "
        f"{s['file_bytes_uncompressed'] / mb:.1f} MB"
    )
    print(f"  {'verify (s)':28s}{s['laeo_verify_s']:12.3f}")
    print(f"\nImage dataset ({im['source']}): {im['frames']} frames 64x64x3")
    print(
        f"  raw images {im['raw_image_bytes'] / mb:.0f} MB -> file {im['file_bytes'] / mb:.0f}"
        f" MB ({im['raw_image_bytes'] / im['file_bytes']:.1f}x), write {im['write_s']:.1f} s"
    )
    raw_small = im["small_set_raw_image_bytes"]
    for comp, v in im["small_set_by_compression"].items():
        print(
            f"  small set {comp:>5s}: {raw_small / v['file_bytes']:5.2f}x smaller than raw, "
            f"write {v['write_s']:.2f} s, load {v['load_s']:.3f} s"
        )
    print("\nPeak memory, image dataset, load + 20 random batches of 256 frames")
    print(
        f"  {'mode':10s}{'peak RSS MB':>12s}{'after import':>13s}{'peak anon':>10s}"
        f"{'file MB':>9s}{'load s':>9s}{'batch ms':>10s}"
    )
    for mode, v in mem.items():
        print(
            f"  {mode:10s}{v['peak_rss_mb']:12.0f}{v['import_rss_mb']:13.0f}"
            f"{v['peak_anon_after_load_mb']:10.0f}{v['end_rss_file_mb']:9.0f}"
            f"{v['load_s']:9.3f}{v['sample_batch_s'] * 1e3:10.2f}"
        )
    print(
        "  (peak RSS = VmHWM; peak anon = private memory after load; file MB = file-backed pages "
        "mapped at the end:\n   the mmap cache's pages are shared page cache, reclaimable)"
    )


if __name__ == "__main__":
    main()
