"""numba settings for biosteer's kernels: where compiled kernels are cached, and threads.

The grid search and the large-flock engine are compiled with ``cache=True``: a cold compile
takes tens of seconds, a cached load well under a second. numba checks only the stamp of a
kernel's own file, while a kernel holds the code of the other modules' kernels it calls: after
an edit of ``grid_kernels.py`` alone, a cached ``large_kernels.build_lists`` would still run the
old search (it did, and crashed). So the cache lives in a folder named by a digest of every
biosteer module that uses numba (``kernel_key``), under ``$XDG_CACHE_HOME/biosteer/numba`` or
``~/.cache/biosteer/numba`` (the temporary folder where that is not writable): any edit of any
of them starts a fresh folder (a few MB each; beyond the 8 most recently used, those idle for a
day are deleted, see ``prune``). A ``NUMBA_CACHE_DIR`` the user set is used as it is. Import
this module before numba compiles any biosteer kernel.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

#: flocks smaller than this run the kernels on one thread: waking the other threads costs
#: more than it saves (up to milliseconds per kernel when the cores are shared)
SERIAL_BELOW = 20_000
#: key folders of the cache kept (the most recently used), see ``prune``
KEEP_FOLDERS = 8
#: hex digits of a key folder's name (``kernel_key``)
KEY_DIGITS = 16


def user_cache_dir() -> Path:
    """The user-level folder for biosteer's numba caches (created on demand)."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "biosteer" / "numba"


def kernel_key(package_dir: Path | None = None) -> str:
    """Digest (``KEY_DIGITS`` hex digits) of the text of every module of the package
    (``biosteer``'s folder by default) that mentions numba, with its path in the package."""
    root = package_dir or Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        text = path.read_bytes()
        if b"numba" in text:
            digest.update(path.relative_to(root).as_posix().encode() + b"\0" + text)
    return digest.hexdigest()[:KEY_DIGITS]


def prune(current: Path, keep: int = KEEP_FOLDERS, idle_s: float = 86400.0) -> list[Path]:
    """Mark the key folder ``current`` as used now and delete its sibling key folders beyond
    the ``keep`` most recently used that have not been used for ``idle_s`` seconds (each
    edit of a kernel module leaves one behind). Returns the folders deleted. Every process
    that starts with a folder marks it, so only a process running for over ``idle_s`` while
    ``keep`` newer keys appeared can lose its folder; numba then compiles again."""
    import re
    import shutil
    import time

    try:
        os.utime(current)
        name = re.compile(f"[0-9a-f]{{{KEY_DIGITS}}}")
        others = [p for p in current.parent.iterdir()
                  if p != current and p.is_dir() and name.fullmatch(p.name)]
        by_use = sorted(others, key=lambda p: p.stat().st_mtime, reverse=True)
    except OSError:
        return []
    now = time.time()
    gone = []
    for old in by_use[max(keep - 1, 0):]:
        try:
            if now - old.stat().st_mtime > idle_s:
                shutil.rmtree(old, ignore_errors=True)
                gone.append(old)
        except OSError:
            continue
    return gone


def configure_cache() -> str:
    """Point numba's cache at the folder of the current kernels (see the module notes) and
    return it; a ``NUMBA_CACHE_DIR`` already set is returned as it is."""
    chosen = os.environ.get("NUMBA_CACHE_DIR")
    if chosen:
        return chosen
    key = kernel_key()
    # a read-only home (containers, cluster nodes): the temporary folder, per user
    for base in (user_cache_dir(), Path(tempfile.gettempdir()) / f"biosteer-numba-{os.getuid()}"):
        folder = base / key
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            continue
        if os.access(folder, os.W_OK):
            break
    else:
        raise OSError(f"numba cache: neither {user_cache_dir()} nor the temporary folder is "
                      "writable; set NUMBA_CACHE_DIR to a writable folder")
    prune(folder)
    os.environ["NUMBA_CACHE_DIR"] = str(folder)
    # numba reads the variable when it is imported: update a config that is already loaded
    import sys

    config = sys.modules.get("numba.core.config")
    if config is not None:
        config.CACHE_DIR = str(folder)  # type: ignore[attr-defined]
    return str(folder)


@contextmanager
def kernel_threads(n: int) -> Iterator[None]:
    """Inside the block, numba's parallel kernels use one thread when ``n < SERIAL_BELOW``."""
    if n >= SERIAL_BELOW:
        yield
        return
    import numba

    before = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        yield
    finally:
        numba.set_num_threads(before)


def cached(dispatchers: Iterable[Any]) -> bool | None:
    """Whether numba's on-disk cache holds a compiled version, for the current source, of
    every one of ``dispatchers`` (``@njit(cache=True)`` functions); ``None``: cannot tell."""
    try:
        return all(bool(d._cache._cache_file._load_index()) for d in dispatchers)
    except (AttributeError, OSError):  # numba's cache internals moved: say nothing
        return None
