"""Writing result files atomically: a temporary file beside the target, then a rename."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

__all__ = ["write_atomic", "write_folder_atomic"]


def write_atomic(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    handle = tempfile.NamedTemporaryFile(mode, dir=path.parent, prefix=f".{path.name}.", suffix=".tmp",
                                         delete=False, **({} if mode == "wb" else {"encoding": "utf-8"}))
    try:
        with handle:
            handle.write(data)
        os.chmod(handle.name, 0o666 & ~_umask())   # as an ordinary new file, not the temp file's 0600
        os.replace(handle.name, path)
    except BaseException:
        Path(handle.name).unlink(missing_ok=True)
        raise


def write_folder_atomic(folder: Path, files: dict[str, str | bytes]) -> list[Path]:
    """Write several files into ``folder`` so that nothing half-written is ever left behind.

    Everything is written into a temporary folder beside ``folder`` first. A new
    ``folder`` is that temporary folder renamed; into an existing one each file
    is renamed in place (each rename atomic). Returns the written paths.

    Raises
    ------
    OSError
        If the folder cannot be created or written; then nothing was written.
    """
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.", suffix=".tmp"))
    try:
        for name, data in files.items():
            if isinstance(data, bytes):
                (staging / name).write_bytes(data)
            else:
                (staging / name).write_text(data, encoding="utf-8")
            os.chmod(staging / name, 0o666 & ~_umask())
        if folder.exists():
            for name in files:
                os.replace(staging / name, folder / name)
        else:
            os.chmod(staging, 0o777 & ~_umask())
            os.rename(staging, folder)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return [folder / name for name in files]


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current
