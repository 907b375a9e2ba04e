"""Output folders written all at once: built beside the target, renamed into place.

Every verb that writes a folder (``generate``, ``target -o``, ``report``, ``run``)
goes through :func:`output_folder`::

    from ude_design.outdir import output_folder

    with output_folder("out/wing_rock", ours=lambda d: (d / "report.md").is_file()) as tmp:
        write_everything_into(tmp)          # tmp is an empty folder beside the target
    # here "out/wing_rock" holds exactly what was written into tmp

The folder is built under a temporary name in the target's parent folder (the
same file system, so the final ``rename`` is atomic) and renamed to the target
when the ``with`` block ends normally. When the block raises, be it a user's
mistake (:class:`~ude_design.errors.UdeDesignError`, exit 2), a crash or an
interrupt, the temporary folder is removed, as are the parent folders the helper
created, and the target is left exactly as it was: nothing half-written.

An existing target is replaced only when it is empty or when ``ours(target)``
says it was written by the same verb (a previous run). A folder holding anything
else (foreign files) is refused before any work is done, with an
:class:`~ude_design.errors.OutputError`, unless ``force`` is given: then the
entries written are moved into the existing folder one by one (each replacing the
entry of the same name) and everything else in it is left alone.

``keep_on_failure=True`` moves the folder into place even when the block raises
(the exception still propagates): for work whose partial results are evidence,
such as a run that stops on a failed verification. A run that completes with a
FAIL verdict returns normally and keeps its folder without it.

File-system problems (the target under a file, in ``/proc`` or ``/sys``, no
permission, a target that is a file) are :class:`~ude_design.errors.OutputError`
naming the path, never a bare ``OSError``.
"""

from __future__ import annotations

import errno
import fnmatch
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from .errors import OutputError

__all__ = ["output_folder", "check_output_target", "holds_only", "write_failure", "WRITE_ERRNOS"]

#: ``errno`` values of a write that failed for want of room or of a writable medium (a
#: full disk, a quota, a file too large, a read-only or failing file system): an
#: :class:`~ude_design.errors.OutputError` in one line, never a traceback.
WRITE_ERRNOS = frozenset(getattr(errno, name) for name in
                         ("ENOSPC", "EDQUOT", "EFBIG", "EROFS", "EIO")
                         if hasattr(errno, name))


def _why(exc: OSError) -> str:
    return exc.strerror or exc.__class__.__name__


def write_failure(exc: OSError, path, tmp=None) -> OutputError:
    """The one-line :class:`OutputError` of a write to ``path`` that failed with ``exc``.

    Names the file the system names (``exc.filename``; one under the temporary folder
    ``tmp`` by its place in ``path``) or else ``path``, the reason and its errno name:
    ``cannot write out/x.json (No space left on device, ENOSPC)``."""
    code = errno.errorcode.get(exc.errno) if isinstance(exc.errno, int) else None
    where = exc.filename if exc.filename else path
    if tmp is not None and exc.filename:
        try:
            where = Path(path) / Path(os.fsdecode(exc.filename)).relative_to(tmp)
        except (TypeError, ValueError):
            pass
    return OutputError(f"cannot write {where} ({_why(exc)}{', ' + code if code else ''})")


def check_output_target(target: str | Path, *, ours: Callable[[Path], bool] | None = None,
                        force: bool = False) -> Path:
    """Check, without writing anything, that ``target`` can become an output folder.

    Parameters
    ----------
    target : str or pathlib.Path
        The folder to be written.
    ours : callable, optional
        ``ours(folder) -> bool``: whether an existing, non-empty folder was written by
        the same verb and may be replaced. Without it only an empty folder may be.
    force : bool, default False
        Accept an existing folder holding foreign files (their names are kept).

    Returns
    -------
    pathlib.Path
        The target as a path.

    Raises
    ------
    OutputError
        When the target is a file, lies under a file, holds foreign files (without
        ``force``), or a parent folder is not a folder or not writable.
    """
    if not isinstance(target, (str, os.PathLike)) or not str(target).strip():
        raise OutputError(f"output folder {target!r} is not a path")
    path = Path(target)
    if "\0" in str(path):
        raise OutputError(f"output folder {str(target)!r} contains a NUL character")
    try:
        if path.exists() or path.is_symlink():
            if not path.is_dir():
                raise OutputError(f"output folder {path} exists and is not a folder; "
                                  "choose another path")
            try:
                entries = list(path.iterdir())
            except OSError as exc:
                raise OutputError(f"output folder {path} cannot be read ({_why(exc)})") from None
            if entries and not force and not (ours is not None and ours(path)):
                names = ", ".join(sorted(p.name for p in entries)[:5])
                more = "" if len(entries) <= 5 else f" and {len(entries) - 5} more"
                raise OutputError(f"output folder {path} holds files this command did not "
                                  f"write ({names}{more}); choose another folder or empty it")
            if not os.access(path.parent if str(path.parent) else ".", os.W_OK):
                raise OutputError(f"output folder {path}: its parent folder is not writable")
            return path
        # the nearest existing ancestor must be a writable folder
        ancestor = path.parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise OutputError(f"output folder {path} cannot be created: {ancestor} is not a folder")
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise OutputError(f"output folder {path} cannot be created: {ancestor} is not writable")
    except OSError as exc:
        raise OutputError(f"output folder {path} cannot be used ({_why(exc)})") from None
    return path


def _make_parents(parent: Path) -> list[Path]:
    """Create ``parent`` and its missing ancestors; return those created (deepest last)."""
    missing = []
    p = parent
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    created = []
    for p in reversed(missing):
        try:
            p.mkdir()
        except FileExistsError:       # made meanwhile by another process: not ours to remove
            if not p.is_dir():
                raise
            continue
        created.append(p)
    return created


def _remove_created(created: list[Path]) -> None:
    for p in reversed(created):
        try:
            p.rmdir()
        except OSError:
            break


@contextmanager
def output_folder(target: str | Path, *, ours: Callable[[Path], bool] | None = None,
                  force: bool = False, keep_on_failure: bool = False) -> Iterator[Path]:
    """Build a folder under a temporary name beside ``target``; rename it into place at the end.

    Parameters
    ----------
    target : str or pathlib.Path
        The folder the verb writes (``-o DIR``).
    ours : callable, optional
        ``ours(folder) -> bool``: whether an existing, non-empty ``target`` was written by
        the same verb and may be replaced. Without it only an empty folder is replaced.
    force : bool, default False
        Accept a target holding foreign files: the entries written are moved into it one
        by one, replacing entries of the same name; the others stay.
    keep_on_failure : bool, default False
        Move the folder into place even when the ``with`` block raises (the exception
        still propagates).

    Yields
    ------
    pathlib.Path
        An empty temporary folder in the target's parent folder; write everything here.

    Raises
    ------
    OutputError
        Before the block runs, when the target cannot be used (see
        :func:`check_output_target`); after it, when the rename fails.
    """
    path = check_output_target(target, ours=ours, force=force)
    parent = path.parent if str(path.parent) else Path(".")
    try:
        created = _make_parents(parent)
    except OSError as exc:
        raise OutputError(f"output folder {path} cannot be created ({_why(exc)})") from None
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    except OSError as exc:
        _remove_created(created)
        raise OutputError(f"output folder {path} cannot be created ({_why(exc)})") from None
    try:
        yield tmp
    except BaseException as exc:
        if keep_on_failure:
            try:
                _commit(tmp, path, force)
            except OutputError:
                pass
        shutil.rmtree(tmp, ignore_errors=True)
        if not keep_on_failure:
            _remove_created(created)
        if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
            raise write_failure(exc, path, tmp) from None      # a full disk: one line
        raise
    try:
        _commit(tmp, path, force)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_created(created)
        raise


def _commit(tmp: Path, path: Path, force: bool) -> None:
    """Move the finished ``tmp`` folder to ``path`` (see :func:`output_folder`)."""
    try:
        if not path.exists():
            tmp.replace(path)
            return
        entries = list(path.iterdir())
        if entries and force:
            for entry in sorted(tmp.iterdir()):
                dest = path / entry.name
                if dest.is_dir() and not dest.is_symlink():
                    old = Path(tempfile.mkdtemp(prefix=f".{entry.name}.", suffix=".old", dir=path))
                    dest.replace(old / entry.name)
                    entry.replace(dest)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    entry.replace(dest)
            shutil.rmtree(tmp, ignore_errors=True)
            return
        # swap: the old folder (empty or ours) goes aside, the new one into place
        old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
        aside = old / path.name
        path.replace(aside)
        try:
            tmp.replace(path)
        except OSError:
            aside.replace(path)
            raise
        shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        raise OutputError(f"output folder {path} cannot be written ({_why(exc)})") from None


def holds_only(folder: Path, patterns) -> bool:
    """Whether every entry of ``folder`` matches one of ``patterns`` (``fnmatch``, e.g.
    ``"*.png"``): part of every ``ours`` test, so that a folder holding a verb's marker
    file beside files of the user's is foreign, not replaced."""
    try:
        return all(any(fnmatch.fnmatchcase(e.name, pat) for pat in patterns)
                   for e in Path(folder).iterdir())
    except OSError:
        return False
