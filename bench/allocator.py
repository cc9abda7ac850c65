"""SAC updates at Hopper-v5 shapes with glibc's default allocator thresholds against `tirl.allocator`'s fixed
ones: CPU and kernel ms per update, minor page faults per update and peak RSS, each setting in fresh child
processes, alternated over rounds (the setting is process-wide, so it cannot be undone in one process).

    python bench/allocator.py --members 1 5 15 --rounds 3
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

SETTINGS = ("default", "kept")


def child(members: int, kept: bool, updates: int) -> dict[str, float]:
    """Time `updates` SAC updates after a warm-up of 8, in this process."""
    import torch

    from tirl.allocator import keep_freed_memory

    sys.path.insert(0, os.path.dirname(__file__))
    from sac_update import agent, batches

    torch.set_num_threads(1)
    if kept:
        keep_freed_memory()
    sac, data = agent(members), batches(members)
    for b in data:
        sac.update(*b)
    before, cpu = resource.getrusage(resource.RUSAGE_SELF), time.process_time()
    for i in range(updates):
        sac.update(*data[i % len(data)])
    after = resource.getrusage(resource.RUSAGE_SELF)
    return {"cpu_ms": (time.process_time() - cpu) / updates * 1e3,
            "sys_ms": (after.ru_stime - before.ru_stime) / updates * 1e3,
            "faults": (after.ru_minflt - before.ru_minflt) / updates, "rss_mb": after.ru_maxrss / 1024}


def measure(members: int, setting: str, updates: int) -> dict[str, float]:
    """One child process's figures."""
    out = subprocess.run([sys.executable, __file__, "--child", str(members), setting, str(updates)],
                         check=True, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    return json.loads(out.stdout.splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--members", type=int, nargs="+", default=[1, 5, 15])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--updates", type=int, default=50)
    args = parser.parse_args()
    print(f"1 thread, batch 256, Hopper shapes; load {os.getloadavg()[0]:.1f}; medians of {args.rounds} rounds")
    print("| E | setting | CPU ms / update | kernel ms / update | minor faults / update | peak RSS MB |")
    print("|---|---|---|---|---|---|")
    for members in args.members:
        runs = {s: [] for s in SETTINGS}
        for _ in range(args.rounds):
            for s in SETTINGS:
                runs[s].append(measure(members, s, args.updates))
        med = {s: {k: statistics.median(r[k] for r in runs[s]) for k in runs[s][0]} for s in SETTINGS}
        for s in SETTINGS:
            m = med[s]
            print(f"| {members} | {s} | {m['cpu_ms']:.2f} | {m['sys_ms']:.2f} | {m['faults']:.0f} "
                  f"| {m['rss_mb']:.0f} |")
        print(f"E = {members}: default / kept CPU time {med['default']['cpu_ms'] / med['kept']['cpu_ms']:.3f}x")
    print(f"load at end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "--child":
        print(json.dumps(child(int(sys.argv[2]), sys.argv[3] == "kept", int(sys.argv[4]))))
    else:
        main()
