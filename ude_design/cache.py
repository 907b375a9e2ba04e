"""The per-user cache of compiled objects, which nobody else can plant (docs/security.md).

Shared objects compiled for the host (the ctypes handle of a library, the
simulation and campaign harnesses) are cached by the hash of what they are built
from. They are loaded into the tool's own process, so the cache is guarded:

- It lives in a folder of the user's own: ``$XDG_CACHE_HOME/ude-design/build``
  (an absolute ``XDG_CACHE_HOME`` only), else ``~/.cache/ude-design/build``.
  The folders the tool creates are mode 0700.
- :func:`cache_dir` refuses (a :class:`~ude_design.errors.BuildError`) a cache
  folder, default or given, that is a symbolic link, is not owned by the current
  user, or can be written by the group or by others.
- Every cached object has a record beside it (``<object>.json``) holding the full
  key of its inputs (sources, flags, compiler) and the SHA-256 of its bytes.
  :func:`cached_object` returns a cached object only when both match what was
  just computed; otherwise it builds the object afresh (under a temporary name,
  renamed into place) and writes a new record. An object substituted in the
  cache is therefore rebuilt, never loaded.
"""

from __future__ import annotations

import hashlib
import json
import os
import stat
from pathlib import Path
from typing import Callable

from .errors import BuildError
from .jsonout import dumps

__all__ = ["cache_root", "cache_dir", "cached_object", "object_from_bytes", "file_sha256"]


def cache_root() -> Path:
    """``$XDG_CACHE_HOME/ude-design`` (when absolute), else ``~/.cache/ude-design``."""
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    base = Path(xdg) if xdg and os.path.isabs(xdg) else Path.home() / ".cache"
    return base / "ude-design"


def _guard(d: Path) -> None:
    try:
        st = os.lstat(d)
    except OSError as exc:
        raise BuildError(f"cache folder {d} cannot be read ({exc.strerror})") from None
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise BuildError(f"cache folder {d} is not a plain folder (a link or a file); remove it "
                         "or set XDG_CACHE_HOME to a folder of your own")
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        raise BuildError(f"cache folder {d} is owned by user id {st.st_uid}, not by you "
                         f"({os.getuid()}); it is not used. Remove it or set XDG_CACHE_HOME")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise BuildError(f"cache folder {d} can be written by others (mode "
                         f"{stat.S_IMODE(st.st_mode):o}); it is not used. chmod 700 it, or remove it")


def _make(d: Path) -> None:
    missing = []
    p = d
    while not os.path.lexists(p):
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    for q in reversed(missing):
        try:
            os.mkdir(q, 0o700)
        except FileExistsError:
            pass
        except OSError as exc:
            raise BuildError(f"cannot create the cache folder {q} ({exc.strerror}); set "
                             "XDG_CACHE_HOME to a folder you can write") from None


def cache_dir(explicit: str | Path | None = None, sub: str = "build") -> Path:
    """The guarded cache folder: ``explicit`` when given, else ``cache_root()/sub``.

    Raises
    ------
    BuildError
        The folder cannot be created, or fails the checks of the module docstring.
    """
    if explicit:
        d = Path(explicit)
        _make(d)
        _guard(d)
        return d
    root = cache_root()
    _make(root / sub)
    _guard(root)
    _guard(root / sub)
    return root / sub


def file_sha256(path: str | Path) -> str:
    """The SHA-256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _record(obj: Path) -> Path:
    return obj.with_name(obj.name + ".json")


def _matches(obj: Path, key: str) -> bool:
    try:
        rec = json.loads(_record(obj).read_text())
        return (isinstance(rec, dict) and rec.get("key") == key
                and os.path.isfile(obj) and not os.path.islink(obj)
                and rec.get("sha256") == file_sha256(obj))
    except (OSError, ValueError):
        return False


def cached_object(cache: Path, filename: str, key: str, build: Callable[[Path], None]) -> Path:
    """The object ``cache/filename`` built from inputs whose full hash is ``key``.

    Reused only when its record holds ``key`` and the SHA-256 of its bytes;
    otherwise ``build(tmp_path)`` writes a new object to a temporary path, which is
    renamed into place with a fresh record.

    Parameters
    ----------
    cache : pathlib.Path
        A folder from :func:`cache_dir`.
    filename : str
        The object's name in it (derived from ``key``, so different inputs do not collide).
    key : str
        The full hash of everything the object is built from.
    build : callable
        ``build(path)`` compiles the object into ``path``; raises on failure.
    """
    obj = cache / filename
    if _matches(obj, key):
        return obj
    tmp = cache / f".{filename}.{os.getpid()}.{id(build)}.tmp"
    try:
        build(tmp)
        digest = file_sha256(tmp)
        os.replace(tmp, obj)
    finally:
        if tmp.exists():
            tmp.unlink()
    rtmp = cache / f".{filename}.{os.getpid()}.json.tmp"
    rtmp.write_text(dumps("cache-record", {"key": key, "sha256": digest}, indent=None))
    os.replace(rtmp, _record(obj))
    return obj


def object_from_bytes(cache: Path, filename: str, data: bytes, sha256: str) -> Path:
    """``cache/filename`` holding exactly ``data`` (whose SHA-256 is ``sha256``).

    An existing file is reused only when its bytes have that hash; anything else
    at that name is replaced (written under a temporary name, renamed into place).

    Raises
    ------
    BuildError
        ``data`` does not have the hash ``sha256``.
    """
    if hashlib.sha256(data).hexdigest() != sha256:
        raise BuildError(f"the bytes of {filename} do not match their hash {sha256[:12]}")
    obj = cache / filename
    try:
        if os.path.isfile(obj) and not os.path.islink(obj) and file_sha256(obj) == sha256:
            return obj
    except OSError:
        pass
    tmp = cache / f".{filename}.{os.getpid()}.{id(data)}.tmp"
    try:
        tmp.write_bytes(data)
        os.replace(tmp, obj)
    finally:
        if tmp.exists():
            tmp.unlink()
    return obj
