"""Learning parity of the fast training paths (issue 8; InvertedPendulum-v5 unless --env): the same seeds
trained as separate runs, as one batched ensemble (tirl.seeds), and as an ensemble with bf16 autocast.

Each path trains every seed for --steps steps with deterministic evaluations (10 episodes) every
--steps / 4; the table gives each path's evaluation return per seed at each evaluation, its mean ±
std over seeds, and its wall time. The paths run one after another in fresh `tirl train` processes.

    python bench/learning_parity.py --steps 10000 --seeds 1-3 --json runs/parity.json
    python bench/learning_parity.py --env Hopper-v5 --steps 100000 --seeds 1-3   # issue 26: bf16 vs fp32
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TIRL = [sys.executable, "-m", "tirl"]


def train(args: argparse.Namespace, out: Path, extra: list[str]) -> float:
    """One `tirl train` process; its wall time."""
    cmd = [*TIRL, "train", "--env", args.env, "--steps", str(args.steps), "--warmup", "1000", "--threads", "1",
           "--eval-every", str(args.steps // 4), "--checkpoint-every", str(args.steps), "--no-progress", *extra]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return time.perf_counter() - t0


def curves(runs: list[Path]) -> dict[int, list[float]]:
    """step -> evaluation return of each run."""
    out: dict[int, list[float]] = {}
    for run in runs:
        for line in (run / "evals.jsonl").read_text().splitlines():
            record = json.loads(line)
            out.setdefault(int(record["step"]), []).append(float(record["mean"]))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="InvertedPendulum-v5")
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--seeds", default="1-3")
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    from tirl.seeds import parse_seeds

    seeds = parse_seeds(args.seeds)
    results = {}
    with tempfile.TemporaryDirectory(prefix="tirl-parity-") as tmp:
        root = Path(tmp)
        wall = sum(train(args, root / f"plain-s{s}", ["--seed", str(s), "--out", str(root / f"plain-s{s}"),
                                                      "--precision", "fp32"]) for s in seeds)
        results["separate runs"] = (wall, curves([root / f"plain-s{s}" for s in seeds]))
        for name, extra in (("ensemble fp32", ["--precision", "fp32"]), ("ensemble bf16", ["--precision", "bf16"])):
            out = root / name.replace(" ", "-")
            wall = train(args, out, ["--seeds", args.seeds, "--out", str(out), *extra])
            results[name] = (wall, curves([out / f"{args.env}-none-s{s}" for s in seeds]))
    print(f"{args.env}, seeds {seeds}, {args.steps} steps, 1 torch thread, load {os.getloadavg()[0]:.1f}")
    steps = sorted(next(iter(results.values()))[1])
    print(f"{'path':<15} {'wall s':>7} " + " ".join(f"{'@' + str(s):>16}" for s in steps))
    for name, (wall, curve) in results.items():
        cells = [f"{statistics.mean(curve[s]):7.1f} ± {statistics.pstdev(curve[s]):6.1f}" for s in steps]
        print(f"{name:<15} {wall:7.0f} " + " ".join(f"{c:>16}" for c in cells))
        print(f"{'  per seed':<15} {'':>7} " + " ".join(f"{'/'.join(f'{v:.0f}' for v in curve[s]):>16}" for s in steps))
    if args.json is not None:
        args.json.write_text(json.dumps({n: {"wall_s": w, "curves": c} for n, (w, c) in results.items()}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
