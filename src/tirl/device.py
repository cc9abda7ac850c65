"""`--device auto|cpu|cuda`: where a run's networks, replay batches and SAC updates live while it trains
(`tirl train`, grids), and where `tirl evaluate` and `tirl certify` put the agent and its attacks.

A runtime choice like `--threads`: not part of a run's config or hash, so a run trained on a GPU resumes,
evaluates and exports on a CPU (checkpoints always load to the CPU first) and the other way round. `auto`
takes a CUDA device where torch sees one and the CPU elsewhere; nothing requires a GPU. On the CPU the
trainer's arithmetic is unchanged; on CUDA a resume continues the run, but not bitwise (cuBLAS kernels
are not deterministic), and PA-ATLA is refused (its adversary attacks each observation on the CPU).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from tirl.errors import UsageError

if TYPE_CHECKING:  # torch loads when a device is resolved: grids validate `device:` torch-free
    import torch

DEVICES = ("auto", "cpu", "cuda")


def resolve_device(requested: str) -> torch.device:
    """The torch device for --device requested; cuda where none is visible is one clear line."""
    import torch

    if requested not in DEVICES:
        raise UsageError(f"unknown --device {requested!r}; valid: {', '.join(DEVICES)}")
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if requested == "cuda" and not torch.cuda.is_available():
        raise UsageError("--device cuda: torch sees no CUDA device on this machine; valid here: auto, cpu")
    return torch.device(requested)


def is_cpu(requested: str) -> bool:
    """Whether --device requested works on the CPU here (a cuda that is not visible is refused later, not here)."""
    import torch

    return requested == "cpu" or (requested == "auto" and not torch.cuda.is_available())


def rng_state(device: torch.device) -> dict[str, torch.Tensor]:
    """The device's own generator state (CUDA draws the policy's noise there), for a checkpoint; {} on the CPU."""
    import torch

    return {"cuda": torch.cuda.get_rng_state(device)} if device.type == "cuda" else {}


def set_rng_state(device: torch.device, state: dict[str, torch.Tensor]) -> None:
    """Restore rng_state(device) where the run continues on CUDA (on the CPU, torch's own state suffices)."""
    import torch

    if device.type == "cuda" and "cuda" in state:
        torch.cuda.set_rng_state(state["cuda"], device)
