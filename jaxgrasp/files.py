"""Writing files into a user's folder without following links or clobbering what is there.

    write_atomic(folder / 'meta.json', lambda f: f.write(text.encode()))
    write_text_atomic(folder / 'meta.json', text)
    check_writable(folder, '--out')                       # a file can be created in folder
    check_out_file('demo.png', '--out', 'demo.png')       # this file can be written

Each write goes to a fresh temp file in the target's folder, created with O_EXCL under a random
name (`tempfile.mkstemp`), so a planted symlink or a user's file of a fixed name (`.write_test`,
`meta.json.tmp`) is never opened; it is renamed over the target only when complete, so a killed
process leaves the old file or the new one, never half of one. A target that is itself a symlink
is replaced by the new file; the file it pointed to is left as it was.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path: str | os.PathLike, write: Callable[[BinaryIO], None]) -> None:
    """Calls `write(file)` on a fresh temp file beside `path`, then renames it onto `path`.

    The file gets the permissions a plain `open(path, 'w')` would give (0666 less the umask); on
    any error the temp file is removed and the error raised, `path` untouched.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def replace_folder(directory: str | os.PathLike, fill: Callable[[Path], None]) -> Path:
    """Calls `fill(folder)` on a new folder beside `directory`, then puts it in `directory`'s
    place; a folder already there is replaced only once the new one is complete, so a failure
    leaves it intact. The new folder gets a plain `mkdir`'s permissions."""
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=directory.parent, prefix=f".{directory.name}.new-"))
    try:
        os.chmod(tmp, 0o777 & ~_umask())
        fill(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = directory.with_name(f"{tmp.name.replace('.new-', '.old-', 1)}")
    if directory.exists():
        directory.rename(old)
    tmp.rename(directory)
    shutil.rmtree(old, ignore_errors=True)
    return directory


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """`path`'s new content `text` (UTF-8), written by `write_atomic`."""
    write_atomic(path, lambda f: f.write(text.encode("utf-8")))


def check_writable(folder: str | os.PathLike, argument: str) -> None:
    """ValueError naming `argument` unless a file can be created in `folder` (probed with an
    anonymous temp file: no name of the user's is touched)."""
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise ValueError(f"{argument}: cannot write to {folder} ({err.strerror})") from None


def check_out_file(out: str | os.PathLike | None, argument: str, example: str) -> None:
    """ValueError naming `argument`, before any work, when the output file `out` cannot be
    written: an existing folder (the message suggests `example` inside it), a path under a file,
    a read-only file or an unwritable folder. None passes (no file asked for)."""
    if out is None:
        return
    path = Path(out)
    if path.is_dir():
        raise ValueError(f"{argument}: {path} is a folder; give the file to write, e.g. "
                         f"{path / example}")
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{argument}: cannot write {path}: {parent} is a file, not a folder")
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(f"{argument}: cannot write {path}: the file is read-only")
    try:
        # A probe file that deletes itself: permissions alone do not tell (root, /proc, ...).
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as err:
        raise ValueError(f"{argument}: cannot write {path}: {parent} is not writable "
                         f"({err.strerror})") from None
