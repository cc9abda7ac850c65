"""Atomic, checksummed, pickle-free persistence for run directories.

Every file is written to a temporary name and renamed into place, so a crash never leaves a half-
written file; a manifest records each file's SHA-256 so truncation or corruption is detected on load.
Torch files are read with `weights_only=True`: tensors and plain containers only, no code execution.
"""

from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable

import torch

from tirl.errors import UsageError

MANIFEST = "manifest.json"


def atomic_write(path: Path, write: Callable[[Any], None]) -> None:
    """Call write(file) on a temp file beside path, fsync, then rename over path (a full disk: UsageError)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as e:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):
            raise UsageError(f"disk full while writing {path}; nothing was replaced (free space, then retry "
                             "or --resume)") from None
        raise


def write_json(path: Path, obj: Any) -> None:
    atomic_write(path, lambda f: f.write((json.dumps(obj, indent=2, sort_keys=True) + "\n").encode()))


def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise UsageError(f"missing file {path}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UsageError(f"{path} is not valid JSON ({e})") from None


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def save_torch(path: Path, obj: Any) -> None:
    """torch.save of tensors and plain containers, atomically."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    atomic_write(path, lambda f: f.write(buf.getbuffer()))


def load_torch(path: Path) -> Any:
    """Weights-only load: refuses pickled code; corrupt files raise a one-line UsageError."""
    if not path.exists():
        raise UsageError(f"missing file {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises UnpicklingError, RuntimeError or EOFError depending on damage
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UsageError(f"cannot load {path}: not a safe tirl checkpoint ({first[:160]})") from None


def write_manifest(directory: Path, names: list[str]) -> None:
    """Record the SHA-256 of each file, written last so it only ever describes complete files."""
    write_json(directory / MANIFEST, {n: sha256(directory / n) for n in names})


def verify_manifest(directory: Path) -> None:
    """Raise UsageError if any file listed in the manifest is missing or changed."""
    manifest = read_json(directory / MANIFEST)
    for name, digest in manifest.items():
        p = directory / name
        if not p.exists():
            raise UsageError(f"checkpoint file {p} is missing")
        if sha256(p) != digest:
            raise UsageError(f"checkpoint file {p} is corrupted or truncated (checksum mismatch)")
