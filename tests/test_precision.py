"""--precision auto: bf16 only with native bf16 (AMX, AVX512-BF16, CUDA); one warning line for an explicit bf16
without it; the resolved value is what config.json holds, so a run that said nothing keeps the fp32 hash."""

from __future__ import annotations

from pathlib import Path

import pytest

from conftest import PENDULUM
from tirl import precision
from tirl.cli import main
from tirl.errors import UsageError
from tirl.experiments.grid import config_digest
from tirl.precision import cpu_flags, resolve_precision
from tirl.run import RunDir, TrainConfig

ICE_LAKE = {"avx2", "avx512f", "avx512bw", "avx512_vnni"}  # AVX-512 but no bf16 arithmetic
SAPPHIRE_RAPIDS = ICE_LAKE | {"avx512_bf16", "amx_bf16", "amx_tile"}


@pytest.mark.parametrize("flags, device, expected", [
    ({"avx2"}, "cpu", "fp32"), (ICE_LAKE, "cpu", "fp32"), (SAPPHIRE_RAPIDS, "cpu", "bf16"),
    ({"avx512_bf16"}, "cpu", "bf16"), ({"amx_bf16"}, "cpu", "bf16"), (set(), "cuda", "bf16"),
])
def test_auto_picks_bf16_only_with_native_bf16(flags: set[str], device: str, expected: str, capsys) -> None:
    assert resolve_precision("auto", device, flags) == expected
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("flags, warned", [(ICE_LAKE, True), (SAPPHIRE_RAPIDS, False)])
def test_explicit_bf16_warns_in_one_line_without_native_bf16(flags: set[str], warned: bool, capsys) -> None:
    assert resolve_precision("bf16", "cpu", flags) == "bf16"
    assert resolve_precision("fp32", "cpu", flags) == "fp32"
    err = capsys.readouterr().err
    assert (err.startswith("tirl: warning: --precision bf16") and err.count("\n") == 1) if warned else err == ""


def test_unknown_precision_is_rejected() -> None:
    with pytest.raises(UsageError, match="unknown --precision 'fp16'; valid: auto, fp32, bf16"):
        resolve_precision("fp16", "cpu", set())


def test_cpu_flags_read_from_cpuinfo(tmp_path: Path) -> None:
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nmodel name\t: Xeon\nflags\t\t: fpu avx2 amx_bf16\n\nprocessor\t: 1\n")
    assert cpu_flags(cpuinfo) == {"fpu", "avx2", "amx_bf16"}
    assert cpu_flags(tmp_path / "missing") == set()


@pytest.mark.parametrize("flag, flags, stored, warned", [
    ([], ICE_LAKE, "fp32", False), ([], SAPPHIRE_RAPIDS, "bf16", False),
    (["--precision", "bf16"], ICE_LAKE, "bf16", True),
])
def test_cli_stores_the_resolved_precision(tmp_path: Path, monkeypatch, capsys, flag: list[str], flags: set[str],
                                           stored: str, warned: bool) -> None:
    monkeypatch.setattr(precision, "cpu_flags", lambda: flags)
    out = tmp_path / "run"
    assert main(["train", "--env", PENDULUM, "--steps", "20", "--warmup", "10", "--threads", "1", "--no-progress",
                 "--out", str(out), *flag]) == 0
    config = RunDir(out).config()
    assert config.precision == stored
    assert ("--precision bf16" in capsys.readouterr().err) == warned
    said_nothing = TrainConfig(env_id=PENDULUM, steps=20, warmup_steps=10).resolved()
    assert (config_digest(config.to_json()) == config_digest(said_nothing.to_json())) == (stored == "fp32")
