"""File writing that never leaves a half-written file behind, never replaces a user's file
unasked, and writes strict JSON."""

from __future__ import annotations

import contextlib
import json
import math
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator
from typing import IO


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[str]:
    """A temporary file name beside `path` (same suffix, so a writer that picks its format by
    extension picks the same one); on a clean exit the file replaces `path` in one rename, on an
    error it is deleted and `path` is untouched."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise FileNotFoundError(f"{path}: folder {folder} does not exist")
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".tmp-", suffix=os.path.basename(path))
    os.close(fd)
    try:
        yield tmp
        # mkstemp makes the file private (0600): a replaced file keeps its own mode (a private
        # 0600 file stays private), a new one gets the mode a plain open() would give it.
        try:
            mode = stat.S_IMODE(os.stat(path).st_mode)
        except FileNotFoundError:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w") -> Iterator[IO]:
    """`atomic_path` opened for writing: "w" (UTF-8 text) or "wb"."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path) as tmp:
        kwargs = {"encoding": "utf-8", "newline": ""} if mode == "w" else {}
        with open(tmp, mode, **kwargs) as f:
            yield f


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write `text` to `path` atomically (see `atomic_path`)."""
    with atomic_open(path, "w") as f:
        f.write(text)


def refuse_existing(paths: Iterable[str | os.PathLike], force: bool = False) -> None:
    """Raise `FileExistsError("OUT exists; pass --force to replace it")` for the first of `paths`
    that is an existing file, unless `force`: a command's named outputs never silently replace
    a file (an existing folder is left to the writer, which says it is one). Files inside a run
    folder the trainer owns (checkpoints, metrics, plots) do not come through here."""
    if force:
        return
    for path in paths:
        if os.path.lexists(path) and not os.path.isdir(path):
            raise FileExistsError(f"{os.fspath(path)} exists; pass --force to replace it")


def strict_json(obj, **kwargs) -> str:
    """`json.dumps(obj)` with every NaN or infinity as null (a figure that is undefined: JSON has
    no NaN, and strict parsers refuse Python's `NaN`)."""

    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    return json.dumps(clean(obj), allow_nan=False, **kwargs)
