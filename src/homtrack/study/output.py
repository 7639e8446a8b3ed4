"""Where a study command's files go: ``--out`` checked before anything runs, the files written
into a staging folder beside it (the same file system) and moved into place as a whole at the end.

A study takes minutes to hours; a report folder that cannot be written must be refused before
it starts, not after, and a second report into the folder of an earlier one must not leave the
earlier one's files (a replay file of a controller no longer run, say) beside the new report.
:class:`StagedOut` does both; ``homtrack verify`` and ``homtrack sweep`` write through it.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import secrets
import shutil
from pathlib import Path

# A folder holding one of these was written by homtrack (a study, a perturbation sweep, a gain
# sweep), so replacing it as a whole loses nothing but an earlier report.
_REPORT_FILES = ("report.json", "sweep.json", "sweep_*.json")


def _is_report_folder(folder: Path) -> bool:
    return any(any(folder.glob(pattern)) for pattern in _REPORT_FILES)


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def check_out(out: str | os.PathLike, flag: str = "--out") -> Path:
    """``out`` as a :class:`~pathlib.Path` if a report folder can be put there, else a
    ``ValueError`` naming ``flag`` and the condition: ``out`` is a file; a folder this process
    cannot write; a folder holding files that are not an earlier homtrack report (replacing it
    would delete them); or its nearest existing parent is a file or not writable."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {str(path)!r} is a file, not a folder: give a folder for the report")
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise ValueError(f"{flag} {str(path)!r} is a folder this user cannot write")
        if any(path.iterdir()) and not _is_report_folder(path):
            raise ValueError(f"{flag} {str(path)!r} holds files that are not a homtrack report (no report.json or "
                             "sweep.json); the report replaces its folder as a whole, so give a new or empty folder")
    parent = _nearest_existing(path.absolute().parent)
    if not parent.is_dir():
        raise ValueError(f"{flag} {str(path)!r} cannot be made: {str(parent)!r} is a file, not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {str(path)!r} cannot be written: its parent folder {str(parent)!r} is not writable")
    return path


def default_checkpoint(out: str | os.PathLike) -> Path:
    """The checkpoint folder a study command keeps its shards in when given none: beside ``out``
    (``.<name>.checkpoint``), so that the same command finds it again after a Ctrl-C."""
    path = Path(out).absolute()
    return path.parent / f".{path.name}.checkpoint"


def check_checkpoint(checkpoint: str | os.PathLike, out: str | os.PathLike) -> None:
    """A ``ValueError`` if ``checkpoint`` lies inside ``out``: the report replaces ``out`` as a
    whole at the end, which would delete the checkpoint with it."""
    ck, folder = Path(checkpoint).absolute().resolve(), Path(out).absolute().resolve()
    if ck == folder or folder in ck.parents:
        raise ValueError(f"--checkpoint {str(checkpoint)!r} is inside --out {str(out)!r}, which the report replaces "
                         "as a whole; keep the checkpoint outside the output folder")


def _fresh_folder(prefix: Path) -> Path:
    """A new folder ``<prefix><random>``, made with the umask's permissions (``mkdtemp``'s 0700
    would become the report folder's)."""
    while True:
        path = Path(f"{prefix}{secrets.token_hex(4)}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue


_RENAME_EXCHANGE = 2  # linux/fs.h


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` in one step (Linux ``renameat2(RENAME_EXCHANGE)``); ``False`` where
    the C library or the file system does not offer it."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    if renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    return False


class StagedOut:
    """A staging folder beside ``out``: write into :attr:`path`, then :meth:`commit` puts it at
    ``out`` as a whole (an earlier folder there is swapped out in one rename where the system
    allows, else moved aside first, then deleted); :meth:`discard` (or leaving a ``with`` block
    by an exception) removes it and leaves ``out`` as it was.

    The constructor checks ``out`` (:func:`check_out`) and creates the staging folder, so an
    unwritable place fails before a study runs."""

    def __init__(self, out: str | os.PathLike, flag: str = "--out") -> None:
        self.out = check_out(out, flag)
        parent = self.out.absolute().parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            self.path = _fresh_folder(parent / f".{self.out.name}.staging-")
        except OSError as err:
            raise ValueError(f"{flag} {str(self.out)!r} cannot be written: {err.strerror} ({err.filename})") from None

    def final(self, path: str | os.PathLike) -> Path:
        """Where ``path``, a file written under :attr:`path`, lies after :meth:`commit`."""
        return self.out / Path(path).absolute().relative_to(self.path)

    def commit(self) -> Path:
        if not self.out.exists():
            os.rename(self.path, self.out)
            return self.out
        if _exchange(self.path, self.out):
            shutil.rmtree(self.path)  # the earlier folder, now at the staging name
            return self.out
        old = _fresh_folder(self.path.parent / f".{self.out.name}.old-")
        os.rename(self.out, old / "previous")
        try:
            os.rename(self.path, self.out)
        except BaseException:
            os.rename(old / "previous", self.out)
            raise
        shutil.rmtree(old)
        return self.out

    def discard(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            shutil.rmtree(self.path)

    def __enter__(self) -> StagedOut:
        return self

    def __exit__(self, kind, value, tb) -> None:
        if kind is None:
            self.commit()
        else:
            self.discard()
