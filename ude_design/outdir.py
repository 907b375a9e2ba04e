"""Output folders: built beside the target, moved into place, and only the verb's own files replaced.

Every verb that writes a folder (``generate``, ``target -o``, ``report``, ``run``,
``compare``, ``robustness``, ``design --plot``) goes through this module::

    from ude_design.outdir import output_folder

    with output_folder("out/wing_rock", verb="report") as tmp:
        write_everything_into(tmp)          # tmp is an empty folder beside the target
    # here "out/wing_rock" holds what was written into tmp, its manifest, and nothing
    # of the user's was removed or replaced

**The manifest.** Each output folder holds ``.ude-design-files.json``
(:data:`MANIFEST`): the verb that wrote it, an optional name (the plant of ``run``,
the library of ``generate``) and every file and folder it wrote, as relative paths.
A later run of the same verb (and name) may remove or replace exactly those entries;
anything else in the folder, at any depth (a file, a link, an empty folder, the
manifest of another verb) is *foreign*.

**The rules.**

* A target that does not exist is created (with its parents).
* An existing folder holding nothing foreign is reused: the entries written replace
  the verb's old ones of the same paths, the verb's old entries that are not written
  again are removed (a folder only when it is empty), and nothing else is touched.
* A folder holding foreign entries is refused before any work is done, with an
  :class:`~ude_design.errors.OutputError`, unless ``force`` is given. With ``force``
  the verb's files are added beside the foreign ones, and still only the verb's own
  entries are replaced: a foreign entry at a path the verb writes (a file of the same
  name, a folder named like one of its files) is refused, even with ``force``. No
  folder is ever removed but an empty one the manifest lists.
* The folder is built under a temporary name in the target's parent folder (the same
  file system) and its entries are moved into place one by one when the ``with``
  block ends normally; the manifest is moved last. A file the user puts into the
  target while the verb runs is left alone (and refused, nothing moved, when it is in
  the way of one of the verb's files).
* When the block raises, be it a user's mistake
  (:class:`~ude_design.errors.UdeDesignError`, exit 2), a crash or an interrupt, the
  temporary folder is removed, as are the parent folders the helper created, and the
  target is left exactly as it was: nothing half-written. ``keep_on_failure=True``
  moves the folder into place even then (the exception still propagates).
* The current folder, or a folder above it, is never a target (``-o .``).

File-system problems (the target under a file, in ``/proc`` or ``/sys``, no
permission, a target that is a file) are :class:`~ude_design.errors.OutputError`
naming the path, never a bare ``OSError``.

A verb that writes in place (``robustness``, whose checkpoint must survive an
interrupt) records each entry with :func:`record_entries` *before* writing it, and
clears its old entries with :func:`remove_own_entries`.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from typing import Iterable, Iterator

from .errors import OutputError
from .jsonout import dumps

__all__ = ["MANIFEST", "output_folder", "check_output_target", "record_entries", "write_failure",
           "WRITE_ERRNOS", "atomic_write", "temporary_name",
           "remove_own_entries"]

#: The manifest every output folder holds: what the verb wrote there.
MANIFEST = ".ude-design-files.json"
_FORMAT = "ude-design output folder"
#: the manifest's own temporary name (rewritten in place by :func:`record_entries`)
_MANIFEST_TMP = re.compile(re.escape(MANIFEST) + r"\.\d+\.tmp")


def _why(exc: OSError) -> str:
    return exc.strerror or exc.__class__.__name__


#: ``errno`` values of a write that failed for want of room or of a writable medium (a
#: full disk, a quota, a file too large, a read-only or failing file system): an
#: :class:`~ude_design.errors.OutputError` in one line, never a traceback.
WRITE_ERRNOS = frozenset(getattr(errno, name) for name in
                         ("ENOSPC", "EDQUOT", "EFBIG", "EROFS", "EIO")
                         if hasattr(errno, name))


def temporary_name(path: Path) -> Path:
    """The name :func:`atomic_write` writes ``path`` under first: ``.NAME.PID.tmp`` beside it."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def atomic_write(path: Path, write) -> None:
    """``write(tmp)`` into :func:`temporary_name` of ``path``, then rename it into place.

    A write that fails (a full disk, a quota, a read-only file system) removes the
    temporary file and raises the one-line :class:`OutputError` of :func:`write_failure`."""
    tmp = temporary_name(path)
    try:
        write(tmp)
        tmp.replace(path)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise write_failure(exc, path) from None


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


def _listed(text) -> str | None:
    """A manifest entry as a clean relative POSIX path, or None when it is not one."""
    if not isinstance(text, str) or not text or "\0" in text or "\\" in text:
        return None
    p = PurePosixPath(text)
    if p.is_absolute() or any(part in ("", ".", "..") for part in text.split("/")):
        return None
    return str(p)


def _read_manifest(folder: Path) -> dict | None:
    """The manifest of ``folder`` as ``{"verb", "name", "files", "dirs"}``, None when it is
    missing or not one of ours (not a regular file, not JSON, wrong shape)."""
    m = folder / MANIFEST
    try:
        if m.is_symlink() or not m.is_file():
            return None
        body = json.loads(m.read_text(encoding="utf-8"))
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    if not isinstance(body, dict) or body.get("format") != _FORMAT \
            or not isinstance(body.get("verb"), str):
        return None
    out = {"verb": body["verb"], "name": body.get("name"), "files": set(), "dirs": set()}
    for key in ("files", "dirs"):
        entries = body.get(key, [])
        if not isinstance(entries, list):
            return None
        for e in entries:
            rel = _listed(e)
            if rel is None or rel == MANIFEST:
                return None
            out[key].add(rel)
    return out


def _matches(manifest: dict | None, verb: str | None, name) -> bool:
    return (manifest is not None and verb is not None and manifest["verb"] == verb
            and (name is None or manifest["name"] == name))


def _ancestors(rel: str) -> list[str]:
    parts = rel.split("/")
    return ["/".join(parts[:k]) for k in range(1, len(parts))]


def _inventory(folder: Path, verb: str | None, name=None):
    """``(own files, own dirs, foreign)`` of an existing ``folder``: relative paths of the
    verb's entries present (regular files and real folders the manifest lists, with no
    link on the way) and of every other entry, at any depth (sorted, folders with ``/``).
    """
    manifest = _read_manifest(folder)
    mine = _matches(manifest, verb, name)
    files = manifest["files"] if mine else set()
    dirs = manifest["dirs"] if mine else set()
    implied = dirs | {a for f in files for a in _ancestors(f)}
    own_files, own_dirs, foreign = set(), set(), []

    def walk(d: Path, rel: str) -> None:
        with os.scandir(d) as it:
            entries = sorted(it, key=lambda e: e.name)
        for e in entries:
            r = f"{rel}{e.name}"
            if e.is_dir(follow_symlinks=False):
                if r in implied:
                    own_dirs.add(r)
                    walk(Path(e.path), r + "/")
                else:
                    foreign.append(r + "/")
            elif e.is_file(follow_symlinks=False) and (
                    r in files or (rel == "" and ((mine and e.name == MANIFEST)
                                                  or _MANIFEST_TMP.fullmatch(e.name)))):
                own_files.add(r)
            else:
                foreign.append(r)
    walk(folder, "")
    return own_files, own_dirs, foreign


def _names(entries: list[str], limit: int = 5) -> str:
    more = "" if len(entries) <= limit else f" and {len(entries) - limit} more"
    return ", ".join(entries[:limit]) + more


def _in_the_way(path: Path, own_files: set, files: Iterable[str] = (),
               dirs: Iterable[str] = ()) -> list[str]:
    """The entries of ``path`` that are not the verb's and stand where it writes one of
    ``files`` (relative paths) or needs one of ``dirs``: a file or link of the user's at
    that path, a folder named like one of its files, a file or link where a folder goes.
    A folder of the user's where the verb needs a folder is not in the way (the verb's
    files go into it; it stays the user's)."""
    hit = set()

    def blocked(rel: str, want_dir: bool) -> None:
        parts = rel.split("/")
        for k in range(1, len(parts) + 1):
            a = "/".join(parts[:k])
            p = path / a
            if not (p.exists() or p.is_symlink()):
                return                      # nothing there, nor below
            if p.is_symlink() or not p.is_dir():
                if a not in own_files:
                    hit.add(a)              # a file or link of the user's
                return                      # the verb's own file: replaced, or removed first
            if k == len(parts) and not want_dir:
                hit.add(a)                  # a folder where a file goes
    for f in files:
        blocked(f, False)
    for d in dirs:
        blocked(d, True)
    return sorted(hit)


def _refuse_in_the_way(path: Path, hit: list[str], when: str) -> None:
    shown = _names([f"{h}/" if (path / h).is_dir() and not (path / h).is_symlink() else h
                    for h in hit])
    raise OutputError(f"output folder {path}: {shown} {'is' if len(hit) == 1 else 'are'} not "
                      f"this command's (not listed in its {MANIFEST}) and in the way of its "
                      f"files{when}; nothing is replaced, not even with --force: move "
                      f"{'it' if len(hit) == 1 else 'them'} away or choose another folder")


def _is_cwd_or_above(path: Path) -> bool:
    try:
        here = Path.cwd().resolve()
        there = path.resolve()
    except OSError:
        return False
    return there == here or there in here.parents


def check_output_target(target: str | Path, *, verb: str | None = None, name=None,
                        force: bool = False, files: Iterable[str] | None = None) -> Path:
    """Check, without writing anything, that ``target`` can become ``verb``'s output folder.

    Parameters
    ----------
    target : str or pathlib.Path
        The folder to be written.
    verb : str, optional
        The verb writing it (``"run"``, ``"generate"``, ...): the entries its manifest
        lists may be replaced. Without it only an empty folder may be used.
    name : str, optional
        With ``verb``: the manifest must also name this (a plant, a library).
    force : bool, default False
        Accept a folder holding foreign entries (they stay).
    files : iterable of str, optional
        The relative paths the verb will write, when known: a foreign entry in the way
        of one of them is refused now, with or without ``force``.

    Returns
    -------
    pathlib.Path
        The target as a path.

    Raises
    ------
    OutputError
        When the target is a file, lies under a file, is the current folder or above it,
        holds foreign entries (without ``force``) or one in the way of ``files``, or a
        parent folder is not a folder or not writable.
    """
    if not isinstance(target, (str, os.PathLike)) or not str(target).strip():
        raise OutputError(f"output folder {target!r} is not a path")
    path = Path(target)
    if "\0" in str(path):
        raise OutputError(f"output folder {str(target)!r} contains a NUL character")
    if _is_cwd_or_above(path):
        raise OutputError(f"output folder {target} is the current folder or holds it; name a "
                          "new folder for the output, e.g. -o out")
    try:
        if path.exists() or path.is_symlink():
            if not path.is_dir():
                raise OutputError(f"output folder {path} exists and is not a folder; "
                                  "choose another path")
            try:
                own_files, _, foreign = _inventory(path, verb, name)
            except OSError as exc:
                raise OutputError(f"output folder {path} cannot be read ({_why(exc)})") from None
            if foreign and not force:
                m = _read_manifest(path)
                whose = ""
                if m is not None and verb is not None and not _matches(m, verb, name):
                    whose = (f"; it was written by ude-design {m['verb']}"
                             + (f" for {m['name']}" if m["name"] and m["verb"] == verb else ""))
                raise OutputError(f"output folder {path} holds files this command did not "
                                  f"write ({_names(foreign)}){whose}; choose another folder, "
                                  "empty it, or pass --force to write beside them (nothing of "
                                  "theirs is replaced)")
            # the manifest of another verb is never replaced, nor a foreign entry at a
            # path the verb will write (when it says which)
            hit = _in_the_way(path, own_files, [MANIFEST, *(files or ())])
            if hit:
                _refuse_in_the_way(path, hit, "")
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


def _tree(folder: Path) -> tuple[list[str], list[str]]:
    """``(files, dirs)`` under ``folder``, relative, sorted (links are refused: a verb
    writes regular files and folders only)."""
    files, dirs = [], []
    for root, dnames, fnames in os.walk(folder):
        rel = Path(root).relative_to(folder)
        for d in list(dnames):
            p = Path(root) / d
            if p.is_symlink():
                raise OutputError(f"output folder: {p} is a link; a verb writes files only")
            dirs.append(str(PurePosixPath(*rel.parts, d)))
        for f in fnames:
            p = Path(root) / f
            if not stat.S_ISREG(p.lstat().st_mode):
                raise OutputError(f"output folder: {p} is not a regular file")
            files.append(str(PurePosixPath(*rel.parts, f)))
    return sorted(files), sorted(dirs)


def _manifest_body(verb: str, name, files, dirs) -> str:
    return dumps("output-folder", {"format": _FORMAT, "version": 1, "verb": verb, "name": name,
                                   "files": sorted(set(files) - {MANIFEST}),
                                   "dirs": sorted(set(dirs))}, indent=1)


@contextmanager
def output_folder(target: str | Path, *, verb: str, name=None, force: bool = False,
                  keep_on_failure: bool = False) -> Iterator[Path]:
    """Build a folder under a temporary name beside ``target``; move it into place at the end.

    Parameters
    ----------
    target : str or pathlib.Path
        The folder the verb writes (``-o DIR``).
    verb : str
        The verb writing it, recorded in the folder's manifest (module docstring).
    name : str, optional
        Recorded too, and required of an existing manifest (a plant, a library).
    force : bool, default False
        Accept a target holding foreign entries: they stay, and the verb's files are
        added beside them.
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
        :func:`check_output_target`); after it, when a foreign entry is in the way of
        the verb's files or a move fails (the target is then as it was).
    """
    if not isinstance(verb, str) or not verb:
        raise OutputError(f"output_folder: verb must be a verb's name, got {verb!r}")
    path = check_output_target(target, verb=verb, name=name, force=force)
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
                _commit(tmp, path, verb, name)
            except OutputError:
                pass
        shutil.rmtree(tmp, ignore_errors=True)
        if not keep_on_failure or not path.exists():
            _remove_created(created)
        if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS:
            raise write_failure(exc, path, tmp) from None      # a full disk: one line
        raise
    try:
        _commit(tmp, path, verb, name)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if not path.exists():
            _remove_created(created)
        raise


def _commit(tmp: Path, path: Path, verb: str, name) -> None:
    """Move the finished ``tmp`` folder to ``path`` (see the module docstring)."""
    try:
        files, dirs = _tree(tmp)
        (tmp / MANIFEST).write_text(_manifest_body(verb, name, files, dirs), encoding="utf-8")
        if not (path.exists() or path.is_symlink()):
            try:
                os.rename(tmp, path)      # a new folder: one atomic rename
                return
            except OSError:
                if not path.exists():     # not because one appeared meanwhile
                    raise
        own_files, own_dirs, _ = _inventory(path, verb, name)
        hit = _in_the_way(path, own_files, [*files, MANIFEST], dirs)
        if hit:
            _refuse_in_the_way(path, hit, "")
        old = _read_manifest(path)
        listed_dirs = old["dirs"] if _matches(old, verb, name) else set()
        # a folder of the user's that the verb's files go into stays the user's: not listed
        theirs = {d for d in dirs if (path / d).is_dir() and d not in own_dirs}
        if theirs:
            (tmp / MANIFEST).write_text(_manifest_body(verb, name, files, set(dirs) - theirs),
                                        encoding="utf-8")
        new_files, new_dirs = set(files), set(dirs)
        stale = sorted(own_files - new_files - {MANIFEST})
        # an own file where a folder is now written goes first
        for f in stale:
            if any(a == f for d in (*new_files, *new_dirs) for a in _ancestors(d)):
                (path / f).unlink()
        for d in sorted(new_dirs, key=lambda s: s.count("/")):
            (path / d).mkdir(exist_ok=True)
        for f in files:
            os.replace(tmp / f, path / f)
        os.replace(tmp / MANIFEST, path / MANIFEST)
        for f in stale:
            try:
                (path / f).unlink()
            except FileNotFoundError:
                pass
        for leftover in path.glob(MANIFEST + ".*.tmp"):
            if _MANIFEST_TMP.fullmatch(leftover.name) and leftover.is_file():
                leftover.unlink()
        for d in sorted((own_dirs & listed_dirs) - new_dirs, key=lambda s: -s.count("/")):
            try:
                (path / d).rmdir()        # only when empty: a folder with anything in it stays
            except OSError:
                pass
        shutil.rmtree(tmp, ignore_errors=True)
    except OSError as exc:
        raise OutputError(f"output folder {path} cannot be written ({_why(exc)})") from None


# ------------------------------------------------------------------ in-place writers
def record_entries(folder: str | Path, *, verb: str, name=None, files: Iterable[str] = (),
                   dirs: Iterable[str] = ()) -> None:
    """Add ``files`` and ``dirs`` (relative paths) to ``folder``'s manifest, creating it:
    call it *before* writing them, so that an interrupted verb leaves nothing unlisted
    (a file written under a temporary name and renamed lists both names). Listed
    temporary names (``*.tmp``) that no longer exist are dropped."""
    folder = Path(folder)
    m = _read_manifest(folder)
    old_f, old_d = (m["files"], m["dirs"]) if _matches(m, verb, name) else (set(), set())
    new_f = {_listed(str(PurePosixPath(f))) for f in files}
    new_d = {_listed(str(PurePosixPath(d))) for d in dirs}
    if None in new_f or None in new_d:
        raise OutputError(f"output folder {folder}: not a relative path in {list(files) + list(dirs)}")
    keep_f = {f for f in old_f if not f.endswith(".tmp") or (folder / f).is_file()} | new_f
    keep_d = old_d | new_d
    tmp = folder / f"{MANIFEST}.{os.getpid()}.tmp"
    try:
        tmp.write_text(_manifest_body(verb, name, keep_f, keep_d), encoding="utf-8")
        os.replace(tmp, folder / MANIFEST)
    except OSError as exc:
        raise OutputError(f"output folder {folder} cannot be written ({_why(exc)})") from None


def remove_own_entries(folder: str | Path, *, verb: str, name=None, manifest: bool = False) -> None:
    """Remove ``verb``'s files from ``folder`` and its folders that are then empty; the
    rest stays. The manifest is kept (listing nothing) unless ``manifest``."""
    folder = Path(folder)
    files, dirs, _ = _inventory(folder, verb, name)
    m = _read_manifest(folder)
    mine = _matches(m, verb, name)
    try:
        for f in sorted(files - {MANIFEST}):
            (folder / f).unlink()
        # only the folders it lists: one of the user's it wrote into stays
        for d in sorted(dirs & (m["dirs"] if mine else set()), key=lambda s: -s.count("/")):
            try:
                (folder / d).rmdir()
            except OSError:
                pass
        if manifest:
            if mine:
                (folder / MANIFEST).unlink(missing_ok=True)
        else:
            record_entries(folder, verb=verb, name=name)
    except OSError as exc:
        raise OutputError(f"output folder {folder} cannot be written ({_why(exc)})") from None
