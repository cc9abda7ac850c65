"""SAC training throughput on Hopper-v5: tirl vs Stable-Baselines3 and SBX (its JAX port, `sbx-rl`, a
bench-only dependency: skipped with one line where it is not importable), several seeds as one batched
ensemble (aggregate steps/s), the mixed ensemble of SAC, BDR and VQ K = 5e5 x 5 seeds (--mixed), VQ
overhead, peak RSS, each configuration's roof fraction, and both cores used two ways (--both-cores).

Every measurement runs in a fresh subprocess (this script re-invoked with --worker) with the same
torch thread count. The timed window is N = --steps environment steps, each with one gradient update,
after W = --warmup uniform-random steps; the first update (and, for VQ, the codebook initialisation
at the end of warm-up) and the final evaluation/checkpoint fall outside the window.

Roof fraction: after the window, one more update runs under a recorder of its matrix products (every
mm / bmm / baddbmm / addmm the update dispatches, forward and backward, with its shapes, strides and
dtype); the bench then times those products alone, on fresh tensors of the same layout, in the same
process and thread count (best of 3 rounds). The fraction is that time divided by the measured time
per step (of the whole ensemble, for an ensemble): 1.0 would be a step that is nothing but its GEMMs.
SBX's products run inside XLA, where the recorder cannot see them: its row has no roof fraction.
Each run also reports its CPU seconds per step and a CPU roof (the products' CPU seconds over the
step's): on a machine loaded past its cores these distort far less than wall time.

Both cores (--both-cores): one run and the --seeds ensemble each as one process at 2 torch threads and
as 2 concurrent processes at 1 thread (aggregate steps/s of the two), to pick how a grid fills 2 cores.
--device cuda runs tirl (and SB3) on the GPU: --seeds takes several ensemble sizes (--seeds 5 15 50), the
clocks synchronise the device before reading, and the roof times the recorded products on the GPU too.

--segments S splits the timed window into S equal parts and prints each part's step time of every VQ
row against defense none's same part (is the VQ overhead growing as training goes on?); --concurrent
starts every configuration of a repeat at once, so a long VQ-vs-none window sees the same machine load.

    python bench/train_throughput.py --steps 3000 --warmup 1000 --codebook-sizes 10000 100000 500000
    python bench/train_throughput.py --steps 2000 --seeds 5 --bf16 --codebook-sizes     # issue 8 target 2
    python bench/train_throughput.py --steps 300 --threads 1 --seeds 5 --mixed --codebook-sizes   # issue 26
    python bench/train_throughput.py --threads 1 --steps 1500 --warmup 5000 --seeds 5 --both-cores --codebook-sizes
    python bench/train_throughput.py --threads 1 --steps 20000 --warmup 5000 --codebook-sizes 500000 --peers \
        --segments 4 --concurrent                                    # VQ over a long run (issue 26.5)
    python bench/train_throughput.py --threads 1 --steps 100 --seeds 5 --mixed --codebook-sizes --peers \
        --full-replay 1000000                                        # peak RSS, full 1e6 replays (26.8)
    python bench/train_throughput.py --device cuda --threads 1 --steps 1000 --warmup 1000 --seeds 5 15 50 \
        --codebook-sizes 500000 --peers sb3                          # the GPU benchmark (issue 26.4)
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

ENV_ID = "Hopper-v5"
DEVICE = "cpu"  # the worker's --device (set by worker(); the clocks synchronise it)


GEMM_OPS = ("mm", "bmm", "baddbmm", "addmm")


def recorded_gemms(step: Callable[[], Any]) -> list[tuple[Any, list, dict]]:
    """The matrix products step() dispatches (forward and backward): (op, argument layouts, kwargs)."""
    import torch
    from torch.utils._python_dispatch import TorchDispatchMode

    ops = {getattr(torch.ops.aten, name).default for name in GEMM_OPS}

    class Recorder(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            if func in ops:
                calls.append((func, [(a.shape, a.stride(), a.dtype) if isinstance(a, torch.Tensor) else a
                                     for a in args], kwargs))
            return func(*args, **kwargs)

    calls: list[tuple[Any, list, dict]] = []
    with Recorder():
        step()
    return calls


def gemm_seconds(calls: list[tuple[Any, list, dict]], min_time: float = 0.2,
                 rounds: int = 3) -> tuple[float, float]:
    """Wall and CPU seconds to run the recorded products once, alone, on random tensors of the recorded layouts
    (best round of each)."""
    import torch

    def tensor(shape, stride, dtype):
        size = 1 + sum((n - 1) * s for n, s in zip(shape, stride))
        return torch.as_strided(torch.randn(size, device=DEVICE).to(dtype), shape, stride)

    work = [(f, [tensor(*a) if isinstance(a, tuple) else a for a in args], kw) for f, args, kw in calls]
    best = (float("inf"), float("inf"))
    for r in range(rounds + 1):  # round 0 warms up
        n, (t0, c0) = 0, clock()
        while (elapsed := clock()[0] - t0) < min_time or n == 0:
            for f, args, kw in work:
                f(*args, **kw)
            n += 1
        cpu = clock()[1] - c0
        best = (min(best[0], elapsed / n), min(best[1], cpu / n)) if r else best
    return best


def set_threads(threads: int) -> None:
    """Pin torch intra-op threads (the env vars are also set for the subprocess by the parent)."""
    import torch

    torch.set_num_threads(threads)


def peak_rss_mib() -> float:
    """Peak resident set size of this process in MiB (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def window_marks(warmup: int, steps: int, segments: int) -> list[int]:
    """The steps at which the timed window's clock is read: its start, each segment's end."""
    return [warmup + k * steps // segments for k in range(segments + 1)]


Seconds = list[tuple[float, float]]  # (wall, CPU) seconds of each segment of a timed window


def clock() -> tuple[float, float]:
    """Wall-clock and this process's CPU seconds (all its threads), after the GPU's queued work where DEVICE is
    one: on a loaded machine the CPU seconds of a 1-thread run are the steadier figure."""
    if DEVICE == "cuda":
        import torch

        torch.cuda.synchronize()
    return time.perf_counter(), time.process_time()


def durations(marks: dict[int, tuple[float, float]], edges: list[int]) -> Seconds:
    """Wall and CPU seconds of each segment between consecutive edges."""
    return [(marks[b][0] - marks[a][0], marks[b][1] - marks[a][1]) for a, b in zip(edges[:-1], edges[1:])]


def fill(replay, seed: int = 0) -> None:
    """Write a replay buffer to capacity with random transitions, every page touched, as at the end of a run as
    long as its capacity (peak RSS with full replays; a VQ codebook then initialises from all of them)."""
    rng = np.random.default_rng(seed)
    for name in ("obs", "act", "rew", "next_obs", "terminated"):
        rng.standard_normal(dtype=np.float32, out=getattr(replay, name))
    replay.size, replay.pos = replay.capacity, 0


def run_tirl(defense: str, codebook_size: int | None, warmup: int, steps: int, out_dir: Path,
             precision: str = "fp32", segments: int = 1,
             replay: int | None = None) -> tuple[Seconds, tuple[float, float]]:
    """Wall and CPU seconds of each segment of the N steps after tirl's Trainer's first update (timestamps around
    update()), and the seconds of one update's GEMMs alone. replay: a replay of that capacity, filled first."""
    import torch

    from tirl import train as training
    from tirl.run import TrainConfig

    total = warmup + steps
    config = TrainConfig(env_id=ENV_ID, defense=defense, codebook_size=codebook_size, steps=total,
                         warmup_steps=warmup, eval_every=10 * total, checkpoint_every=10 * total,
                         eval_episodes=1, replay_size=replay or total, precision=precision)
    trainer = training.start(config, out_dir, progress=False, device=torch.device(DEVICE))
    if replay:
        fill(trainer.replay)
    marks: dict[int, tuple[float, float]] = {}
    edges = window_marks(warmup, steps, segments)
    update = trainer.update

    def timed_update() -> dict[str, Any]:
        """The Trainer's update, stamping the wall clock after the first one and at each segment's end."""
        metrics = update()
        if trainer.step in edges:
            marks[trainer.step] = clock()
        return metrics

    trainer.update = timed_update  # instance attribute: the loop calls self.update()
    trainer.train()  # the final eval + checkpoint run after the last stamp
    return durations(marks, edges), gemm_seconds(recorded_gemms(update))


def run_ensemble(configs: list, warmup: int, steps: int, out_dir: Path, segments: int = 1,
                 replay: int | None = None) -> tuple[Seconds, tuple[float, float]]:
    """Wall and CPU seconds of each segment of the window of configs trained as one ensemble (tirl.seeds), and the
    seconds of one ensemble update's GEMMs alone. replay: every member's replay of that capacity, filled first."""
    import dataclasses

    import torch

    from tirl import seeds as ensembles

    total = warmup + steps
    configs = [dataclasses.replace(c, steps=total, warmup_steps=warmup, eval_every=10 * total,
                                   checkpoint_every=10 * total, eval_episodes=1, replay_size=replay or total)
               for c in configs]
    ensemble = ensembles.start_ensemble(configs, [out_dir / f"m{i}" for i in range(len(configs))], progress=False,
                                        device=torch.device(DEVICE))
    for i, member in enumerate(ensemble.members if replay else []):
        fill(member.replay, seed=i)
    marks: dict[int, tuple[float, float]] = {}
    edges = window_marks(warmup, steps, segments)
    update = ensembles.update

    def timed_update(agent, members):
        """The ensemble's update, stamping the wall clock after the first one and at each segment's end."""
        metrics = update(agent, members)
        if members[0].step in edges:
            marks[members[0].step] = clock()
        return metrics

    ensembles.update = timed_update  # the module global SeedEnsemble.train calls
    ensemble.train()
    gemms = recorded_gemms(lambda: update(ensemble.agent, ensemble.members))
    return durations(marks, edges), gemm_seconds(gemms)


def ensemble_configs(spec: dict[str, Any]) -> list:
    """The members of a seeds ensemble (one config, spec["seeds"] seeds) or of the mixed one (SAC, BDR at the
    preset bW and VQ at spec["codebook_size"], spec["seeds"] seeds each, method-major)."""
    import dataclasses

    from tirl.run import TrainConfig

    base = TrainConfig(env_id=ENV_ID, precision=spec.get("precision", "fp32"))
    methods = [base]
    if spec["impl"] == "tirl-mixed":
        methods += [TrainConfig(env_id=ENV_ID, defense="bdr", precision=base.precision),
                    TrainConfig(env_id=ENV_ID, defense="vq", codebook_size=spec["codebook_size"],
                                precision=base.precision)]
    return [dataclasses.replace(m, seed=s) for m in methods for s in range(spec["seeds"])]


def run_sb3(warmup: int, steps: int, segments: int = 1,
            jax: bool = False) -> tuple[Seconds, tuple[float, float] | None]:
    """Wall and CPU seconds of each segment of N steps after SB3 SAC's (or, jax, SBX's) first update, timed by a
    callback, and the seconds of one of its updates' GEMMs alone (None for SBX: XLA's are not seen)."""
    from stable_baselines3.common.callbacks import BaseCallback

    if jax:
        from sbx import SAC
    else:
        from stable_baselines3 import SAC

    from tirl.envs import make_env

    # SB3 updates after env step t for t > learning_starts; on_step(t) runs before that update.
    first, last = warmup + 2, warmup + steps + 2  # window: updates W+2..W+N+1, env steps W+3..W+N+2
    edges = window_marks(first, steps, segments)

    class Stamps(BaseCallback):
        """Records perf_counter at the two window edges."""

        def __init__(self) -> None:
            super().__init__()
            self.marks: dict[int, tuple[float, float]] = {}

        def _on_step(self) -> bool:
            if self.num_timesteps in edges:
                self.marks[self.num_timesteps] = clock()
            return True

    stamps = Stamps()
    model = SAC("MlpPolicy", make_env(ENV_ID, seed=0), learning_starts=warmup, batch_size=256,
                buffer_size=last, learning_rate=3e-4, gamma=0.99, tau=0.005, ent_coef="auto",
                train_freq=1, gradient_steps=1, policy_kwargs={"net_arch": [256, 256]},
                seed=0, verbose=0, **({} if jax else {"device": DEVICE}))
    model.learn(total_timesteps=last, callback=stamps)
    seconds = durations(stamps.marks, edges)
    if jax:
        return seconds, None
    return seconds, gemm_seconds(recorded_gemms(lambda: model.train(gradient_steps=1, batch_size=256)))


def worker(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one measurement described by spec in this (fresh) process; returns its numbers."""
    global DEVICE
    DEVICE = spec.get("device", "cpu")
    set_threads(spec["threads"])
    import torch

    members, segments = 1, spec.get("segments", 1)
    with tempfile.TemporaryDirectory(prefix="tirl-bench-") as tmp:
        if spec["impl"] in ("sb3", "sbx"):
            seconds, gemm_s = run_sb3(spec["warmup"], spec["steps"], segments, jax=spec["impl"] == "sbx")
        elif spec["impl"] in ("tirl-seeds", "tirl-mixed"):
            configs = ensemble_configs(spec)
            members = len(configs)
            seconds, gemm_s = run_ensemble(configs, spec["warmup"], spec["steps"], Path(tmp), segments,
                                           spec.get("replay"))
        else:
            seconds, gemm_s = run_tirl(spec["defense"], spec.get("codebook_size"), spec["warmup"], spec["steps"],
                                     Path(tmp) / "run", spec.get("precision", "fp32"), segments, spec.get("replay"))
    edges = window_marks(0, spec["steps"], segments)
    sps = members * spec["steps"] / sum(wall for wall, _ in seconds)
    cpu_s = sum(cpu for _, cpu in seconds) / (members * spec["steps"])
    return {"steps_per_s": sps, "members": members, "cpu_ms_per_step": 1000 * cpu_s,
            "roof_fraction_cpu": None if gemm_s is None else gemm_s[1] / (cpu_s * members),
            "segment_steps_per_s": [members * (b - a) / t for a, b, (t, _) in zip(edges[:-1], edges[1:], seconds)],
            "gemm_ms_per_update": None if gemm_s is None else 1000 * gemm_s[0],
            "roof_fraction": None if gemm_s is None else gemm_s[0] * sps / members, "peak_rss_mib": peak_rss_mib(),
            "torch_threads": torch.get_num_threads(), "loadavg_1m_end": os.getloadavg()[0]}


def launch(spec: dict[str, Any]) -> tuple[subprocess.Popen, Path, Any]:
    """Start worker(spec) in a fresh Python subprocess with the thread count pinned (torch, BLAS and XLA)."""
    env = dict(os.environ)
    threads = spec["threads"]
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[var] = str(threads)
    if spec["impl"] == "sbx":
        env["JAX_PLATFORMS"] = "cpu"
        env["XLA_FLAGS"] = (f"--xla_cpu_multi_thread_eigen={str(threads > 1).lower()} "
                            f"intra_op_parallelism_threads={threads}")
    fd, result_path = tempfile.mkstemp(suffix=".json")
    os.close(fd)
    stderr = tempfile.TemporaryFile(mode="w+")
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", json.dumps(spec), "--json", result_path]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=stderr), Path(result_path), stderr


def collect(spec: dict[str, Any], proc: subprocess.Popen, result_path: Path, stderr: Any) -> dict[str, Any]:
    """Wait for a launched worker and read its numbers."""
    try:
        if proc.wait() != 0:
            stderr.seek(0)
            raise RuntimeError(f"worker {spec} failed (rc {proc.returncode}):\n{stderr.read()[-3000:]}")
        return json.loads(result_path.read_text())
    finally:
        stderr.close()
        result_path.unlink()


def combined(results: list[dict[str, Any]]) -> dict[str, Any]:
    """The numbers of one configuration's concurrent processes as one: steps/s summed (aggregate), roof
    fractions averaged, the largest RSS."""
    if len(results) == 1:
        return results[0]
    roofs = [r["roof_fraction"] for r in results]
    gemms = [r["gemm_ms_per_update"] for r in results]
    return {"steps_per_s": sum(r["steps_per_s"] for r in results), "members": sum(r["members"] for r in results),
            "cpu_ms_per_step": statistics.mean(r["cpu_ms_per_step"] for r in results),
            "segment_steps_per_s": [sum(x) for x in zip(*(r["segment_steps_per_s"] for r in results))],
            "gemm_ms_per_update": None if None in gemms else statistics.mean(gemms),
            "roof_fraction": None if None in roofs else statistics.mean(roofs),
            "roof_fraction_cpu": None if None in roofs else statistics.mean(r["roof_fraction_cpu"] for r in results),
            "peak_rss_mib": max(r["peak_rss_mib"] for r in results), "torch_threads": results[0]["torch_threads"],
            "loadavg_1m_end": max(r["loadavg_1m_end"] for r in results), "processes": results}


def run_group(group: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Run these configurations at once, each as spec["procs"] (default 1) concurrent processes."""
    started = {label: [launch(spec) for _ in range(spec.get("procs", 1))] for label, spec in group.items()}
    return {label: combined([collect(group[label], *p) for p in procs]) for label, procs in started.items()}


def machine_info(threads: int) -> dict[str, Any]:
    """CPU model, core count, versions and the torch thread count used."""
    import gymnasium
    import stable_baselines3
    import torch

    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    gpu = torch.cuda.get_device_name() if torch.cuda.is_available() else None
    return {"cpu": cpu, "gpu": gpu, "nproc": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
            "python": platform.python_version(), "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "threads": threads, "loadavg_start": os.getloadavg()}


def specs(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The measurements to run, keyed by a display label (a peer that is not importable: one line, skipped)."""
    base = {"threads": args.threads, "warmup": args.warmup, "steps": args.steps, "segments": args.segments,
            "device": args.device, "replay": args.full_replay}
    out = {"tirl none": {**base, "impl": "tirl", "defense": "none"}}
    for peer in args.peers:
        if peer == "sbx" and importlib.util.find_spec("sbx") is None:
            print("sbx: skipped (sbx-rl is not importable here; `pip install sbx-rl` to time the JAX peer)")
            continue
        out[peer] = {**base, "impl": peer}
    for n in ensembles(args):
        out[f"tirl {n} seeds"] = {**base, "impl": "tirl-seeds", "seeds": n}
    if args.mixed:
        out["tirl mixed 15"] = {**base, "impl": "tirl-mixed", "seeds": 5, "codebook_size": 500_000}
    if args.both_cores:
        for label in [label for label in out if label.startswith("tirl")]:
            out[f"{label} 2 threads"] = {**out[label], "threads": 2}
            out[f"{label} 2 procs"] = {**out[label], "procs": 2}
    if args.bf16:
        out["tirl none bf16"] = {**base, "impl": "tirl", "defense": "none", "precision": "bf16"}
        for n in ensembles(args):
            out[f"tirl {n} seeds bf16"] = {**base, "impl": "tirl-seeds", "seeds": n, "precision": "bf16"}
    for k in args.codebook_sizes:
        out[f"tirl vq K={k}"] = {**base, "impl": "tirl", "defense": "vq", "codebook_size": k}
    return out


def ensembles(args: argparse.Namespace) -> list[int]:
    """The --seeds ensemble sizes to time (a size of 1 is the plain run, timed anyway)."""
    return [n for n in args.seeds if n > 1]


def summarized(spec: dict[str, Any], runs: list[dict[str, Any]]) -> dict[str, Any]:
    """A configuration's repeats: median steps/s (per segment too) and roof fraction, best GEMM time, peak RSS."""
    roofs, gemms = [x["roof_fraction"] for x in runs], [x["gemm_ms_per_update"] for x in runs]
    return {"spec": spec, "runs": runs, "steps_per_s": statistics.median(x["steps_per_s"] for x in runs),
            "cpu_ms_per_step": statistics.median(x["cpu_ms_per_step"] for x in runs),
            "segment_steps_per_s": [statistics.median(x) for x in zip(*(r["segment_steps_per_s"] for r in runs))],
            "roof_fraction": None if None in roofs else statistics.median(roofs),
            "roof_fraction_cpu": None if None in roofs else statistics.median(x["roof_fraction_cpu"] for x in runs),
            "gemm_ms_per_update": None if None in gemms else min(gemms),
            "peak_rss_mib": max(x["peak_rss_mib"] for x in runs)}


def measure(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """All runs, repeats interleaved and each repeat's order rotated by one, so drift in machine load and the
    slow first process of a run (seen on the AMD EPYC) hit every configuration alike (--concurrent: a repeat's
    configurations all at once)."""
    todo = specs(args)
    runs: dict[str, list[dict[str, Any]]] = {label: [] for label in todo}
    for r in range(args.repeats):
        first = r % len(todo)
        order = list(todo)[first:] + list(todo)[:first]
        for group in [todo] if args.concurrent else [{label: todo[label]} for label in order]:
            for label, res in run_group(group).items():
                runs[label].append(res)
                print(f"  [{r + 1}/{args.repeats}] {label:<24} {res['steps_per_s']:8.1f} steps/s  "
                      f"{res['peak_rss_mib']:7.0f} MiB  load {res['loadavg_1m_end']:.1f}",
                      file=sys.stderr, flush=True)
    return {label: summarized(todo[label], rs) for label, rs in runs.items()}


def cell(value: float | None, fmt: str, width: int, unit: str = "") -> str:
    """A table cell: value formatted (and its unit), or '-' where there is none."""
    return f"{'-' if value is None else format(value, fmt) + unit:>{width}}"


def report(info: dict[str, Any], results: dict[str, dict[str, Any]],
           args: argparse.Namespace) -> dict[str, Any]:
    """Print the table and return the summary that --json writes."""
    gpu = f" | GPU {info['gpu']} (--device {args.device})" if args.device == "cuda" else ""
    print(f"machine: {info['cpu']}{gpu} | nproc {info['nproc']} (affinity {info['affinity']}) | "
          f"torch {info['torch']} | SB3 {info['stable_baselines3']} | gymnasium {info['gymnasium']} | "
          f"threads {info['threads']} | loadavg at start {info['loadavg_start'][0]:.2f}")
    print(f"{ENV_ID}: warm-up {args.warmup} steps excluded, timed {args.steps} steps "
          f"(1 update/step, batch 256), median of {args.repeats}")
    info["loadavg_end"] = os.getloadavg()
    none, sb3 = results["tirl none"]["steps_per_s"], results.get("sb3", {}).get("steps_per_s")
    header = (f"{'run':<24} {'steps/s':>9} {'ms/step':>9} {'CPU ms':>7} {'vs SB3':>8} {'vs none':>8} "
              f"{'GEMM ms':>9} {'roof':>6} {'CPU roof':>8} {'peak RSS MiB':>13}")
    print(header + "\n" + "-" * len(header))
    for label, r in results.items():
        sps = r["steps_per_s"]
        r["ms_per_step"] = 1000 / sps  # per member step, for an ensemble (aggregate)
        r["ratio_vs_sb3"] = None if sb3 is None else sps / sb3
        r["step_time_ratio_vs_none"] = none / sps  # (vq step time) / (none step time)
        print(f"{label:<24} {sps:9.1f} {r['ms_per_step']:9.2f} {r['cpu_ms_per_step']:7.2f} "
              f"{cell(r['ratio_vs_sb3'], '.2f', 8, 'x')} "
              f"{r['step_time_ratio_vs_none']:7.2f}x {cell(r['gemm_ms_per_update'], '.2f', 9)} "
              f"{cell(r['roof_fraction'], '.2f', 6)} {cell(r['roof_fraction_cpu'], '.2f', 8)} "
              f"{r['peak_rss_mib']:13.0f}")
    if info["loadavg_end"][0] > info["affinity"]:
        print(f"WARNING: 1-min load average {info['loadavg_end'][0]:.1f} > {info['affinity']} cores: "
              "other processes competed for the CPU; absolute figures are unreliable")
    for peer in ("sb3", "sbx"):
        if peer in results:
            cpu = results[peer]["cpu_ms_per_step"] / results["tirl none"]["cpu_ms_per_step"]
            print(f"tirl/{peer.upper()} throughput ratio: {none / results[peer]['steps_per_s']:.2f} "
                  f"(by CPU time per step: {cpu:.2f})")
    for label, r in results.items():
        if " seeds" in label and sb3 is not None:
            print(f"{label[5:]}: aggregate steps/s vs one SB3 run: {r['ratio_vs_sb3']:.2f}x")
    for label in results:
        if label.endswith(" 2 procs"):
            one = label.removesuffix(" 2 procs")
            ratio = results[label]["steps_per_s"] / results[f"{one} 2 threads"]["steps_per_s"]
            print(f"both cores, {one[5:]}: 2 processes x 1 thread / 1 process x 2 threads = {ratio:.2f}x "
                  f"({'processes' if ratio > 1 else 'threads'} faster)")
    for label, r in results.items():
        if "vq" in label:
            cpu = r["cpu_ms_per_step"] / results["tirl none"]["cpu_ms_per_step"]
            print(f"VQ step-time overhead {label[5:]}: {r['step_time_ratio_vs_none']:.2f}x of defense none "
                  f"(CPU time per step: {cpu:.2f}x)")
            if args.segments > 1:
                parts = [n / v for n, v in zip(results["tirl none"]["segment_steps_per_s"], r["segment_steps_per_s"])]
                print(f"  per segment of {args.steps // args.segments} steps: {' '.join(f'{x:.2f}x' for x in parts)}")
    roofed = [label for label in results if label.startswith("tirl") and results[label]["roof_fraction"] is not None]
    best = max(roofed, key=lambda k: results[k]["steps_per_s"])
    print("CPU ms: the process's CPU seconds (all its threads) per member step over the window")
    print("GEMM ms: one update's (the whole ensemble's) matrix products timed alone; roof = that / time per step")
    print("CPU roof: the same GEMMs' CPU seconds over the step's CPU seconds (steadier on a loaded machine)")
    print(f"roof fraction: {results[best]['roof_fraction']:.2f} ({best}, the fastest tirl configuration; "
          f"CPU roof {results[best]['roof_fraction_cpu']:.2f})")
    return {"machine": info, "env": ENV_ID, "warmup": args.warmup, "steps": args.steps,
            "repeats": args.repeats, "results": results,
            "tirl_over_sb3": results["tirl none"]["ratio_vs_sb3"], "best": best,
            "roof_fraction": results[best]["roof_fraction"]}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line flags."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3000, help="timed env steps (each with one update)")
    p.add_argument("--warmup", type=int, default=1000, help="random warm-up steps (learning_starts), untimed")
    p.add_argument("--repeats", type=int, default=1, help="fresh-process repeats per configuration (median)")
    p.add_argument("--threads", type=int, default=2, help="torch intra-op threads in every subprocess")
    p.add_argument("--codebook-sizes", type=int, nargs="*", default=[10_000, 100_000, 500_000],
                   help="VQ codebook sizes K to time (give the flag with no values to skip VQ)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1],
                   help="also time this many seeds as one batched ensemble (several sizes: one row each)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where tirl and SB3 train")
    p.add_argument("--bf16", action="store_true", help="also time --precision bf16 (one run, and the ensemble)")
    p.add_argument("--mixed", action="store_true",
                   help="also time the mixed 15-member ensemble: SAC, BDR and VQ K=500000, 5 seeds each")
    p.add_argument("--full-replay", type=int, metavar="N",
                   help="tirl's replays of capacity N, written full before training (peak RSS of long runs)")
    p.add_argument("--peers", nargs="*", choices=("sb3", "sbx"), default=["sb3", "sbx"],
                   help="other SAC implementations to time beside tirl (give the flag with no values for none)")
    p.add_argument("--both-cores", action="store_true",
                   help="also time one run and the --seeds ensemble at 2 threads and as 2 concurrent processes")
    p.add_argument("--segments", type=int, default=1, help="report the timed window's steps/s in this many parts")
    p.add_argument("--concurrent", action="store_true", help="start a repeat's configurations all at once")
    p.add_argument("--json", type=Path, help="write the numbers here")
    p.add_argument("--worker", help=argparse.SUPPRESS)  # internal: one measurement, spec as JSON
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run every measurement in subprocesses, print the table, optionally write JSON."""
    args = parse_args(argv)
    if args.worker is not None:
        result = worker(json.loads(args.worker))
        args.json.write_text(json.dumps(result))
        return 0
    if args.steps < 1 or args.warmup < 1 or args.repeats < 1 or not 1 <= args.segments <= args.steps:
        raise SystemExit("--steps, --warmup and --repeats must be >= 1, --segments between 1 and --steps")
    if args.device == "cuda" and not __import__("torch").cuda.is_available():
        raise SystemExit("--device cuda: torch sees no CUDA device here; run without --device (the CPU)")
    if args.both_cores and args.threads != 1:
        raise SystemExit("--both-cores compares 2 threads and 2 processes against --threads 1; give --threads 1")
    info = machine_info(args.threads)
    summary = report(info, measure(args), args)
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
