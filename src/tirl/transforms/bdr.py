"""Bit-depth reduction: per-dimension uniform quantization with bin width bW (paper Fig. 3)."""

from __future__ import annotations

import torch

from tirl.errors import UsageError
from tirl.transforms.base import Transform, straight_through

BDR_MODES = ("round", "floor")


class BDR(Transform):
    """round: nearest multiple of bW (paper); floor: lower bin edge (official code)."""

    name = "bdr"

    def __init__(self, bin_width: float, mode: str = "round"):
        super().__init__()
        if not bin_width > 0:
            raise UsageError(f"BDR bin width must be > 0, got {bin_width}")
        if mode not in BDR_MODES:
            raise UsageError(f"unknown BDR mode {mode!r}; valid: {', '.join(BDR_MODES)}")
        self.bin_width = float(bin_width)
        self.mode = mode

    def quantize(self, s: torch.Tensor) -> torch.Tensor:
        """The bin representative of each coordinate (no gradient)."""
        op = torch.round if self.mode == "round" else torch.floor
        return op(s / self.bin_width) * self.bin_width

    def forward(self, s: torch.Tensor) -> torch.Tensor:
        return straight_through(s, self.quantize(s.detach()))

    def equivalent(self, other: Transform) -> bool:
        return type(other) is BDR and (other.bin_width, other.mode) == (self.bin_width, self.mode)

    def extra_repr(self) -> str:
        return f"bin_width={self.bin_width}, mode={self.mode}"
