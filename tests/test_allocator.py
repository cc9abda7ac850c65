"""tirl.allocator: with glibc's thresholds fixed, a batched SAC update reuses freed memory instead of faulting
it in afresh; the trainer sets them."""

from __future__ import annotations

import json
import platform
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import PENDULUM
from tirl import train
from tirl.run import TrainConfig

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"

FAULTS_PER_UPDATE = """
import json, resource, sys, torch
from tirl.agent.sac import SAC
from tirl.allocator import keep_freed_memory
from tirl.transforms import Identity
torch.set_num_threads(1)
if sys.argv[1] == "kept":
    keep_freed_memory()
E, B = 5, 256
torch.manual_seed(0)
sac = SAC(11, 3, Identity(), ensemble=E)
data = [torch.randn(E, B, 11), torch.rand(E, B, 3) * 2 - 1, torch.randn(E, B), torch.randn(E, B, 11), torch.zeros(E, B)]
for _ in range(10):
    sac.update(*data)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    sac.update(*data)
print(json.dumps((resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 20))
"""


def faults_per_update(setting: str) -> float:
    out = subprocess.run([sys.executable, "-c", FAULTS_PER_UPDATE, setting], check=True, capture_output=True,
                         text=True)
    return json.loads(out.stdout)


@pytest.mark.skipif(not GLIBC, reason="the thresholds are glibc's")
def test_a_five_member_update_stops_page_faulting_once_freed_memory_is_kept() -> None:
    default, kept = faults_per_update("default"), faults_per_update("kept")
    if default < 200:
        pytest.skip(f"this glibc already reuses the update's memory ({default:.0f} faults per update)")
    assert kept < default / 5, (default, kept)  # ~1,500 against ~0 here


def test_training_keeps_freed_memory(tmp_path: Path, monkeypatch) -> None:
    calls = []
    monkeypatch.setattr(train, "keep_freed_memory", lambda: calls.append(True) or GLIBC)
    config = TrainConfig(env_id=PENDULUM, defense="none", steps=20, warmup_steps=10, eval_every=10**9, eval_episodes=1)
    train.start(config, tmp_path / "run", progress=False).train()
    assert calls
