"""Atomic file output for every writer in the package: a file is either the old one or the whole
new one, never a truncated mix (a kill, a full disk or two writers at once leave no half file).

    >>> from grammar.atomic import atomic_write, check_output_path
    >>> out = check_output_path("fit.npz", ".npz")              # before the long work: fails early
    >>> atomic_write(out, lambda f: np.savez(f, joints=joints))  # f: a binary file object
"""
from __future__ import annotations

import os
import tempfile
from typing import Callable, IO


def atomic_write(path: str, write: Callable[[IO[bytes]], object], mode: str = "wb") -> str:
    """Writes `path` atomically: `write(f)` fills a unique temporary file in the same folder
    (`f` is open in `mode`, "wb" or "w"), which is flushed, synced and renamed over `path` with
    os.replace. On any error the temporary file is removed and `path` is left as it was. Parent
    folders are created. Returns path. Writers given a file object (np.savez(f, ...),
    json.dump(obj, f)) never add an extension of their own, so `path` is exactly the file written."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8", "newline": ""})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp makes it 0600: keep the mode of the file it replaces, else a normal file's.
        os.chmod(tmp, os.stat(path).st_mode & 0o777 if os.path.exists(path) else 0o644)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def check_output_path(path: str, extension: str | None = None, what: str = "--out") -> str:
    """Checks, before any long work, that `path` can be written: not empty, not a folder, its
    folder exists or can be made, and writable; with `extension` (".npz") the name must end in it.
    Raises ValueError naming `what` and the path. Returns path."""
    path = os.fspath(path) if path is not None else ""
    if not path.strip():
        raise ValueError(f"{what}: expected a file name, got an empty one")
    if path.endswith(os.sep) or os.path.isdir(path):
        raise ValueError(f"{what} {path}: is a folder; expected a file name")
    if extension and not path.lower().endswith(extension):
        raise ValueError(f"{what} {path}: expected a {extension} file name")
    folder = os.path.dirname(os.path.abspath(path))
    existing = folder
    while not os.path.isdir(existing):  # the nearest folder that exists is where one would be made
        if os.path.exists(existing):
            raise ValueError(f"{what} {path}: {existing} is a file, not a folder")
        existing = os.path.dirname(existing)
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"{what} {path}: cannot write in {existing}")
    if os.path.exists(path) and not os.access(path, os.W_OK):
        raise ValueError(f"{what} {path}: the file exists and is not writable")
    return path

