"""What hostile input puts where a map, scenario or benchmark file should be, for the tests of the file loaders
and importers (issue 24): links that leave a repository, FIFOs, devices, huge sparse files, folders, binary."""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator
from pathlib import Path

from envs.grid import MAX_FILE_BYTES

KINDS = (
    "symlink-out",
    "symlink-inside",
    "symlink-dev-zero",
    "symlink-loop",
    "fifo",
    "huge-sparse",
    "folder",
    "missing",
    "binary",
    "not-utf8",
)
POSIX = hasattr(os, "mkfifo")  # FIFOs, symbolic links and /dev/zero


def make_hostile(path: Path, kind: str, outside: Path) -> None:
    """Replace the text file at `path` by `kind` (one of `KINDS`); `outside` is a folder a link may lead to."""
    text = path.read_text()
    path.unlink()
    if kind == "symlink-out":
        (outside / path.name).write_text(text)  # valid content, but not the repository's
        path.symlink_to(outside / path.name)
    elif kind == "symlink-inside":
        (path.parent / "real").mkdir()
        (path.parent / "real" / path.name).write_text(text)
        path.symlink_to(Path("real") / path.name)  # relative, stays inside
    elif kind == "symlink-dev-zero":
        path.symlink_to("/dev/zero")  # never ends
    elif kind == "symlink-loop":
        path.symlink_to(path.name)
    elif kind == "fifo":
        os.mkfifo(path)  # opening it to read would block until a writer came
    elif kind == "huge-sparse":
        with open(path, "wb") as handle:
            handle.truncate(MAX_FILE_BYTES + 1)  # a hole: no disk used, but reading it whole would fill memory
    elif kind == "folder":
        path.mkdir()
    elif kind == "binary":
        path.write_bytes(text.encode()[:20] + b"\x00\x01\x02")
    elif kind == "not-utf8":
        path.write_bytes(b"\xff\xfe" + text.encode())
    elif kind != "missing":
        raise ValueError(f"unknown kind {kind!r}; known: {', '.join(KINDS)}")


@contextlib.contextmanager
def unblocked_fifo(path: Path, after_s: float = 5.0) -> Iterator[list[bool]]:
    """Should the code under test block on the FIFO `path` (opening it to read or to write), open and close its
    other end after `after_s` seconds, so that a regression fails the test instead of hanging it; yields a list
    that holds True if that had to happen."""
    done, fired = threading.Event(), []

    def watch() -> None:
        if not done.wait(after_s):
            fired.append(True)
            for flags in (os.O_WRONLY, os.O_RDONLY):  # release a blocked reader, then a blocked writer
                with contextlib.suppress(OSError):  # ENXIO: nobody is reading it
                    os.close(os.open(path, flags | os.O_NONBLOCK))

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        yield fired
    finally:
        done.set()
        watcher.join()
