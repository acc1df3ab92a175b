"""Writing result files atomically: a temporary file beside the target, then a rename.

:func:`write_folder_atomic` does that for all files of a run together: all or none.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

from .errors import AjcliError

__all__ = ["write_atomic", "write_folder_atomic", "OutputError", "output_folder", "output_folders", "staged_file"]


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


def write_folder_atomic(folder: Path, files: dict[str, str | bytes | Path]) -> list[Path]:
    """Write several files into ``folder`` so that a run leaves all of them or none.

    Everything is written into a temporary folder beside ``folder`` first (a
    :class:`~pathlib.Path` value is a file already written beside ``folder``, by
    :func:`staged_file`: it is moved there, not copied). A new
    ``folder`` is that temporary folder renamed; into an existing one each file
    is renamed in place, the file it replaces kept aside until the last rename
    succeeded. Any failure or interrupt (a full disk, Ctrl-C, SIGTERM) puts the
    previous files back and removes the folders this call created, so that the
    previous complete outputs stay. Returns the written paths.

    Parameters
    ----------
    folder : pathlib.Path
        The output folder; it and its missing parents are created.
    files : dict of str to str, bytes or pathlib.Path
        File name in ``folder`` to its content: text (UTF-8), bytes, or the path
        of a finished file on the same file system.

    Returns
    -------
    list of pathlib.Path
        ``folder / name`` for every name of ``files``, in their order.

    Raises
    ------
    OSError
        If the folder cannot be created or written; then nothing was written.
    """
    folder = Path(folder)
    created = _missing_parents(folder)
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(dir=folder.parent, prefix=f".{folder.name}.", suffix=".tmp"))
    except BaseException:
        _remove_empty(created)
        raise
    try:
        for name, data in files.items():
            if isinstance(data, Path):
                os.replace(data, staging / name)
            elif isinstance(data, bytes):
                (staging / name).write_bytes(data)
            else:
                (staging / name).write_text(data, encoding="utf-8")
            os.chmod(staging / name, 0o666 & ~_umask())
        if folder.exists() or folder.is_symlink():
            _replace_in_place(staging, folder, list(files))
        else:
            os.chmod(staging, 0o777 & ~_umask())
            os.rename(staging, folder)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        _remove_empty(created)
        raise
    shutil.rmtree(staging, ignore_errors=True)
    return [folder / name for name in files]


def _replace_in_place(staging: Path, folder: Path, names: list[str]) -> None:
    """Rename each staged file into ``folder``; on any failure undo the renames already done."""
    backup = staging / ".previous"
    backup.mkdir()
    placed: list[str] = []
    try:
        for name in names:
            if (folder / name).exists() or (folder / name).is_symlink():
                os.replace(folder / name, backup / name)
            placed.append(name)
            os.replace(staging / name, folder / name)
    except BaseException:
        for name in reversed(placed):
            with contextlib.suppress(OSError):
                if (backup / name).exists() or (backup / name).is_symlink():
                    os.replace(backup / name, folder / name)
                elif not (staging / name).exists():     # ours was placed: take it away again
                    (folder / name).unlink(missing_ok=True)
        raise


def _missing_parents(folder: Path) -> list[Path]:
    """The parents of ``folder`` that do not exist yet, outermost first."""
    return [p for p in folder.parents if not p.exists() and not p.is_symlink()][::-1]


def _remove_empty(folders: list[Path]) -> None:
    for path in reversed(folders):
        with contextlib.suppress(OSError):
            path.rmdir()                        # only if still empty


class OutputError(AjcliError, ValueError):
    """An input file whose outputs have no folder of their own under OUT."""


def output_folder(out_dir: str | Path, path: str | Path) -> Path:
    """``OUT/<stem>`` of one input file, refusing a stem that would leave OUT (``..``, ``.``)."""
    stem = Path(path).stem
    if stem in ("", ".", "..") or "/" in stem or "\\" in stem or "\0" in stem:
        raise OutputError(f"{path}: its name gives no usable folder under {out_dir} (stem {stem!r}); "
                          "rename the file")
    return Path(out_dir) / stem


def output_folders(out_dir: str | Path, paths: list[str]) -> list[Path]:
    """The output folder of every input; two inputs may not share one (they would overwrite each other)."""
    folders = [output_folder(out_dir, p) for p in paths]
    seen: dict[Path, str] = {}
    for path, folder in zip(paths, folders):
        if folder in seen:
            raise OutputError(f"{seen[folder]} and {path} would both write {folder}: give the files "
                              "different names")
        seen[folder] = path
    return folders


@contextlib.contextmanager
def staged_file(folder: Path, name: str) -> Iterator[TextIO]:
    """A text file streamed while the block runs, to be placed in ``folder`` with the run's other files.

    The file is a temporary one beside ``folder`` (its missing parents are
    created); the block closes it and hands ``Path(handle.name)`` to
    :func:`write_folder_atomic` as the content of ``name``. Whatever was not
    placed when the block ends (a failure, an interrupt) is deleted, and the
    folders made for it are removed again if they are empty: a run that does
    not finish leaves nothing behind.

    Parameters
    ----------
    folder : pathlib.Path
        The output folder the file is meant for; not created here.
    name : str
        The file's name in ``folder`` (part of the temporary file's name).

    Yields
    ------
    typing.TextIO
        The open temporary file (UTF-8, no newline translation).
    """
    folder = Path(folder)
    created = _missing_parents(folder)
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        handle = tempfile.NamedTemporaryFile("w", dir=folder.parent, prefix=f".{folder.name}.{name}.",
                                             suffix=".tmp", delete=False, encoding="utf-8", newline="")
    except BaseException:
        _remove_empty(created)
        raise
    try:
        with handle:
            yield handle
    finally:
        Path(handle.name).unlink(missing_ok=True)      # placed already, or left unfinished
        _remove_empty(created)


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current
