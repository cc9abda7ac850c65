"""SAC training throughput on Hopper-v5: tirl vs Stable-Baselines3, several seeds as one batched
ensemble (aggregate steps/s), the mixed ensemble of SAC, BDR and VQ K = 5e5 x 5 seeds (--mixed), VQ
overhead, peak RSS, and each configuration's roof fraction.

Every measurement runs in a fresh subprocess (this script re-invoked with --worker) with the same
torch thread count. The timed window is N = --steps environment steps, each with one gradient update,
after W = --warmup uniform-random steps; the first update (and, for VQ, the codebook initialisation
at the end of warm-up) and the final evaluation/checkpoint fall outside the window.

Roof fraction: after the window, one more update runs under a recorder of its matrix products (every
mm / bmm / baddbmm / addmm the update dispatches, forward and backward, with its shapes, strides and
dtype); the bench then times those products alone, on fresh tensors of the same layout, in the same
process and thread count (best of 3 rounds). The fraction is that time divided by the measured time
per step (of the whole ensemble, for an ensemble): 1.0 would be a step that is nothing but its GEMMs.

    python bench/train_throughput.py --steps 3000 --warmup 1000 --codebook-sizes 10000 100000 500000
    python bench/train_throughput.py --steps 2000 --seeds 5 --bf16 --codebook-sizes     # issue 8 target 2
    python bench/train_throughput.py --steps 300 --threads 1 --seeds 5 --mixed --codebook-sizes   # issue 26
"""

from __future__ import annotations

import argparse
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

ENV_ID = "Hopper-v5"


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


def gemm_seconds(calls: list[tuple[Any, list, dict]], min_time: float = 0.2, rounds: int = 3) -> float:
    """Seconds to run the recorded products once, alone, on random tensors of the recorded layouts (best round)."""
    import torch

    def tensor(shape, stride, dtype):
        size = 1 + sum((n - 1) * s for n, s in zip(shape, stride))
        return torch.as_strided(torch.randn(size).to(dtype), shape, stride)

    work = [(f, [tensor(*a) if isinstance(a, tuple) else a for a in args], kw) for f, args, kw in calls]
    best = float("inf")
    for r in range(rounds + 1):  # round 0 warms up
        n, t0 = 0, time.perf_counter()
        while (elapsed := time.perf_counter() - t0) < min_time or n == 0:
            for f, args, kw in work:
                f(*args, **kw)
            n += 1
        best = min(best, elapsed / n) if r else best
    return best


def set_threads(threads: int) -> None:
    """Pin torch intra-op threads (the env vars are also set for the subprocess by the parent)."""
    import torch

    torch.set_num_threads(threads)


def peak_rss_mib() -> float:
    """Peak resident set size of this process in MiB (Linux ru_maxrss is in KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def run_tirl(defense: str, codebook_size: int | None, warmup: int, steps: int, out_dir: Path,
             precision: str = "fp32") -> tuple[float, float]:
    """Steps/s of tirl's Trainer over the N steps after the first update (timestamps around update()), and the
    seconds of one update's GEMMs alone."""
    from tirl import train as training
    from tirl.run import TrainConfig

    total = warmup + steps
    config = TrainConfig(env_id=ENV_ID, defense=defense, codebook_size=codebook_size, steps=total,
                         warmup_steps=warmup, eval_every=10 * total, checkpoint_every=10 * total,
                         eval_episodes=1, replay_size=total, precision=precision)
    trainer = training.start(config, out_dir, progress=False)
    marks: dict[int, float] = {}
    update = trainer.update

    def timed_update() -> dict[str, Any]:
        """The Trainer's update, stamping the wall clock after the first and the last one."""
        metrics = update()
        if trainer.step in (warmup, total):
            marks[trainer.step] = time.perf_counter()
        return metrics

    trainer.update = timed_update  # instance attribute: the loop calls self.update()
    trainer.train()  # the final eval + checkpoint run after the last stamp
    return steps / (marks[total] - marks[warmup]), gemm_seconds(recorded_gemms(update))


def run_ensemble(configs: list, warmup: int, steps: int, out_dir: Path) -> tuple[float, float]:
    """Aggregate steps/s (members x steps per second) of configs trained as one ensemble (tirl.seeds), and
    the seconds of one ensemble update's GEMMs alone."""
    import dataclasses

    from tirl import seeds as ensembles

    total = warmup + steps
    configs = [dataclasses.replace(c, steps=total, warmup_steps=warmup, eval_every=10 * total,
                                   checkpoint_every=10 * total, eval_episodes=1, replay_size=total) for c in configs]
    ensemble = ensembles.start_ensemble(configs, [out_dir / f"m{i}" for i in range(len(configs))], progress=False)
    marks: dict[int, float] = {}
    update = ensembles.update

    def timed_update(agent, members):
        """The ensemble's update, stamping the wall clock after the first and the last one."""
        metrics = update(agent, members)
        if members[0].step in (warmup, total):
            marks[members[0].step] = time.perf_counter()
        return metrics

    ensembles.update = timed_update  # the module global SeedEnsemble.train calls
    ensemble.train()
    gemms = recorded_gemms(lambda: update(ensemble.agent, ensemble.members))
    return len(configs) * steps / (marks[total] - marks[warmup]), gemm_seconds(gemms)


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


def run_sb3(warmup: int, steps: int) -> tuple[float, float]:
    """Steps/s of SB3 SAC over N steps after its first update, timed by a callback, and the seconds of one
    of its updates' GEMMs alone."""
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from tirl.envs import make_env

    # SB3 updates after env step t for t > learning_starts; on_step(t) runs before that update.
    first, last = warmup + 2, warmup + steps + 2  # window: updates W+2..W+N+1, env steps W+3..W+N+2

    class Stamps(BaseCallback):
        """Records perf_counter at the two window edges."""

        def __init__(self) -> None:
            super().__init__()
            self.marks: dict[int, float] = {}

        def _on_step(self) -> bool:
            if self.num_timesteps in (first, last):
                self.marks[self.num_timesteps] = time.perf_counter()
            return True

    stamps = Stamps()
    model = SAC("MlpPolicy", make_env(ENV_ID, seed=0), learning_starts=warmup, batch_size=256,
                buffer_size=last, learning_rate=3e-4, gamma=0.99, tau=0.005, ent_coef="auto",
                train_freq=1, gradient_steps=1, policy_kwargs={"net_arch": [256, 256]},
                device="cpu", seed=0, verbose=0)
    model.learn(total_timesteps=last, callback=stamps)
    gemms = recorded_gemms(lambda: model.train(gradient_steps=1, batch_size=256))
    return steps / (stamps.marks[last] - stamps.marks[first]), gemm_seconds(gemms)


def worker(spec: dict[str, Any]) -> dict[str, Any]:
    """Run one measurement described by spec in this (fresh) process; returns its numbers."""
    set_threads(spec["threads"])
    import torch

    members = 1
    with tempfile.TemporaryDirectory(prefix="tirl-bench-") as tmp:
        if spec["impl"] == "sb3":
            sps, gemm_s = run_sb3(spec["warmup"], spec["steps"])
        elif spec["impl"] in ("tirl-seeds", "tirl-mixed"):
            configs = ensemble_configs(spec)
            members = len(configs)
            sps, gemm_s = run_ensemble(configs, spec["warmup"], spec["steps"], Path(tmp))
        else:
            sps, gemm_s = run_tirl(spec["defense"], spec.get("codebook_size"), spec["warmup"], spec["steps"],
                                   Path(tmp) / "run", spec.get("precision", "fp32"))
    return {"steps_per_s": sps, "members": members, "gemm_ms_per_update": 1000 * gemm_s,
            "roof_fraction": gemm_s * sps / members, "peak_rss_mib": peak_rss_mib(),
            "torch_threads": torch.get_num_threads(), "loadavg_1m_end": os.getloadavg()[0]}


def spawn(spec: dict[str, Any]) -> dict[str, Any]:
    """Run worker(spec) in a fresh Python subprocess with the thread count pinned."""
    env = dict(os.environ)
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[var] = str(spec["threads"])
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        result_path = f.name
    try:
        cmd = [sys.executable, os.path.abspath(__file__), "--worker", json.dumps(spec), "--json", result_path]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"worker {spec} failed (rc {proc.returncode}):\n{proc.stderr[-3000:]}")
        return json.loads(Path(result_path).read_text())
    finally:
        os.unlink(result_path)


def machine_info(threads: int) -> dict[str, Any]:
    """CPU model, core count, versions and the torch thread count used."""
    import gymnasium
    import stable_baselines3
    import torch

    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    return {"cpu": cpu, "nproc": os.cpu_count(), "affinity": len(os.sched_getaffinity(0)),
            "python": platform.python_version(), "torch": torch.__version__,
            "stable_baselines3": stable_baselines3.__version__, "gymnasium": gymnasium.__version__,
            "threads": threads, "loadavg_start": os.getloadavg()}


def specs(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """The measurements to run, keyed by a display label."""
    base = {"threads": args.threads, "warmup": args.warmup, "steps": args.steps}
    out = {"tirl none": {**base, "impl": "tirl", "defense": "none"},
           "sb3": {**base, "impl": "sb3"}}
    if args.seeds > 1:
        out[f"tirl {args.seeds} seeds"] = {**base, "impl": "tirl-seeds", "seeds": args.seeds}
    if args.bf16:
        out["tirl none bf16"] = {**base, "impl": "tirl", "defense": "none", "precision": "bf16"}
        if args.seeds > 1:
            out[f"tirl {args.seeds} seeds bf16"] = {**base, "impl": "tirl-seeds", "seeds": args.seeds,
                                                    "precision": "bf16"}
    for k in args.codebook_sizes:
        out[f"tirl vq K={k}"] = {**base, "impl": "tirl", "defense": "vq", "codebook_size": k}
    if args.mixed:
        out["tirl mixed 15"] = {**base, "impl": "tirl-mixed", "seeds": 5, "codebook_size": 500_000}
    return out


def measure(args: argparse.Namespace) -> dict[str, dict[str, Any]]:
    """All runs, repeats interleaved so drift in machine load hits every configuration alike."""
    todo = specs(args)
    runs: dict[str, list[dict[str, Any]]] = {label: [] for label in todo}
    for r in range(args.repeats):
        for label, spec in todo.items():
            res = spawn(spec)
            runs[label].append(res)
            print(f"  [{r + 1}/{args.repeats}] {label:<16} {res['steps_per_s']:8.1f} steps/s  "
                  f"{res['peak_rss_mib']:7.0f} MiB  load {res['loadavg_1m_end']:.1f}",
                  file=sys.stderr, flush=True)
    return {label: {"spec": todo[label], "runs": rs,
                    "steps_per_s": statistics.median(x["steps_per_s"] for x in rs),
                    "roof_fraction": statistics.median(x["roof_fraction"] for x in rs),
                    "gemm_ms_per_update": min(x["gemm_ms_per_update"] for x in rs),
                    "peak_rss_mib": max(x["peak_rss_mib"] for x in rs)}
            for label, rs in runs.items()}


def report(info: dict[str, Any], results: dict[str, dict[str, Any]],
           args: argparse.Namespace) -> dict[str, Any]:
    """Print the table and return the summary that --json writes."""
    print(f"machine: {info['cpu']} | nproc {info['nproc']} (affinity {info['affinity']}) | "
          f"torch {info['torch']} | SB3 {info['stable_baselines3']} | gymnasium {info['gymnasium']} | "
          f"threads {info['threads']} | loadavg at start {info['loadavg_start'][0]:.2f}")
    print(f"{ENV_ID}: warm-up {args.warmup} steps excluded, timed {args.steps} steps "
          f"(1 update/step, batch 256), median of {args.repeats}")
    info["loadavg_end"] = os.getloadavg()
    none = results["tirl none"]["steps_per_s"]
    header = (f"{'run':<20} {'steps/s':>9} {'ms/step':>9} {'vs SB3':>8} {'vs none':>8} {'GEMM ms':>9} "
              f"{'roof':>6} {'peak RSS MiB':>13}")
    print(header + "\n" + "-" * len(header))
    for label, r in results.items():
        sps = r["steps_per_s"]
        r["ms_per_step"] = 1000 / sps  # per member step, for an ensemble (aggregate)
        r["ratio_vs_sb3"] = sps / results["sb3"]["steps_per_s"]
        r["step_time_ratio_vs_none"] = none / sps  # (vq step time) / (none step time)
        print(f"{label:<20} {sps:9.1f} {r['ms_per_step']:9.2f} {r['ratio_vs_sb3']:8.2f}x "
              f"{r['step_time_ratio_vs_none']:7.2f}x {r['gemm_ms_per_update']:9.2f} {r['roof_fraction']:6.2f} "
              f"{r['peak_rss_mib']:13.0f}")
    if info["loadavg_end"][0] > info["affinity"]:
        print(f"WARNING: 1-min load average {info['loadavg_end'][0]:.1f} > {info['affinity']} cores: "
              "other processes competed for the CPU; absolute figures are unreliable")
    print(f"tirl/SB3 throughput ratio: {results['tirl none']['ratio_vs_sb3']:.2f}")
    for label, r in results.items():
        if " seeds" in label:
            print(f"{label[5:]}: aggregate steps/s vs one SB3 run: {r['ratio_vs_sb3']:.2f}x")
    for label, r in results.items():
        if "vq" in label:
            print(f"VQ step-time overhead {label[5:]}: {r['step_time_ratio_vs_none']:.2f}x of defense none")
    best = max((label for label in results if label.startswith("tirl")), key=lambda k: results[k]["steps_per_s"])
    print("GEMM ms: one update's (the whole ensemble's) matrix products timed alone; roof = that / time per step")
    print(f"roof fraction: {results[best]['roof_fraction']:.2f} ({best}, the fastest tirl configuration)")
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
    p.add_argument("--seeds", type=int, default=1, help="also time this many seeds as one batched ensemble")
    p.add_argument("--bf16", action="store_true", help="also time --precision bf16 (one run, and the ensemble)")
    p.add_argument("--mixed", action="store_true",
                   help="also time the mixed 15-member ensemble: SAC, BDR and VQ K=500000, 5 seeds each")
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
    if args.steps < 1 or args.warmup < 1 or args.repeats < 1:
        raise SystemExit("--steps, --warmup and --repeats must be >= 1")
    info = machine_info(args.threads)
    summary = report(info, measure(args), args)
    if args.json is not None:
        args.json.write_text(json.dumps(summary, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
