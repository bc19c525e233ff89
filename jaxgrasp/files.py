"""Writing files into a user's folder without following links or clobbering what is there.

    write_atomic(folder / 'meta.json', lambda f: f.write(text.encode()))
    write_text_atomic(folder / 'meta.json', text)
    check_writable(folder, '--out')                       # a file can be created in folder
    check_out_file('demo.png', '--out', 'demo.png')       # this file can be written
    with folder_lock(folder, shared=True):                # no exclusive writer meanwhile
        ...
    remove_own_file(folder / 'meta.json')                 # a file or a link, never followed
    read_json(folder / 'meta.json')                       # a JSON object, or a ValueError
    read_config_file(folder, ModelConfig.from_dict, 'model config')   # folder/config.json
    read_folder_json(folder, 'graph.json', graph_from_dict, 'knowledge graph')

Each write goes to a fresh temp file in the target's folder, created with O_EXCL under a random
name (`tempfile.mkstemp`), so a planted symlink or a user's file of a fixed name (`.write_test`,
`meta.json.tmp`) is never opened; it is renamed over the target only when complete, so a killed
process leaves the old file or the new one, never half of one. A target that is itself a symlink
is replaced by the new file; the file it pointed to is left as it was. A killed process leaves
its temp file (`.NAME.XXXX.tmp`); `remove_stale_temps` removes those of the names a command
writes, when it holds the folder alone.

A folder is locked by an `flock` on the folder itself (no lock file to leave behind or to plant a
link at): a writer that replaces the folder's contents holds it alone, readers that replace only
their own files share it. Each holder leaves a note, `.jaxgrasp-lock.PID` (its command), so that a
process refused can name who holds the folder; the kernel drops the flock of a dead holder.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shlex
import shutil
import stat
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO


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
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError) and err.filename is None:
            err.filename = os.fspath(path)   # a full disk: say which file it stopped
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


#: The name prefix of a lock holder's note (`folder_lock`); the pid follows.
LOCK_NOTE = ".jaxgrasp-lock."


class FolderInUseError(ValueError):
    """Another live process holds a folder's lock (`folder_lock`)."""


def process_alive(pid: int) -> bool:
    """Whether a process `pid` exists (one of another user's included)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def lock_holders(folder: str | os.PathLike) -> list[tuple[int, str]]:
    """(pid, command) of each live process whose note `folder` holds (`folder_lock`)."""
    holders = []
    for path in Path(folder).glob(f"{LOCK_NOTE}*"):
        pid = path.name[len(LOCK_NOTE):]
        if not pid.isdigit() or not process_alive(int(pid)):
            continue
        try:
            command = " ".join(path.read_text(errors="replace").split())
        except OSError:
            command = "?"
        holders.append((int(pid), command if len(command) <= 160 else command[:157] + "..."))
    return sorted(holders)


def is_lock_note(path: Path) -> bool:
    """Whether `path` is a lock holder's note (not a file of the user's)."""
    return path.name.startswith(LOCK_NOTE) and path.name[len(LOCK_NOTE):].isdigit()


def _in_use(folder: Path, argument: str) -> FolderInUseError:
    holders = lock_holders(folder)
    who = ", ".join(f"process {pid} ({command})" for pid, command in holders) or "another process"
    return FolderInUseError(f"{argument}: {folder} is in use by {who}; wait for it to finish "
                            "(or pass --wait), or use another folder")


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike, argument: str = "folder", *, shared: bool = False,
                wait: bool = False, temps=()):
    """Holds `folder`'s lock for a `with` block: alone, or `shared` with other readers.

    A process that cannot take it raises `FolderInUseError` naming the holders' pids and commands
    (`lock_holders`), or blocks until it can with `wait`. While the lock is held alone (a shared
    lock is taken alone first when nobody else holds it), the notes of dead holders and the stale
    temp files of the target paths `temps` (`remove_stale_temps`) are removed.

    Raises:
      FolderInUseError: held by another process (and not `wait`).
      FileNotFoundError: no `folder`. ValueError: `folder` is a file.
    """
    folder = Path(folder)
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    except FileNotFoundError:
        raise FileNotFoundError(f"{argument}: {folder}: folder not found") from None
    except NotADirectoryError:
        raise ValueError(f"{argument}: {folder} is not a folder") from None
    note = folder / f"{LOCK_NOTE}{os.getpid()}"
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            alone = True
        except BlockingIOError:
            _flock_held(fd, folder, argument, shared, wait)
            alone = not shared
        if alone:
            for path in folder.glob(f"{LOCK_NOTE}*"):
                if is_lock_note(path) and not process_alive(int(path.name[len(LOCK_NOTE):])):
                    path.unlink(missing_ok=True)
            for target in temps:
                remove_stale_temps(target)
            if shared:
                fcntl.flock(fd, fcntl.LOCK_SH)
        with contextlib.suppress(OSError):   # a read-only folder: no note, the flock still holds
            # errors="surrogateescape": an argument's non-UTF-8 bytes as they are.
            note.write_text(shlex.join([Path(sys.argv[0]).name, *sys.argv[1:]]) + "\n",
                            errors="surrogateescape")
        yield
    finally:
        with contextlib.suppress(OSError):
            note.unlink(missing_ok=True)
        os.close(fd)


#: Seconds a reader retries a folder held alone: another reader holds it so while it cleans up.
_READER_PATIENCE = 1.0


def _flock_held(fd: int, folder: Path, argument: str, shared: bool, wait: bool) -> None:
    """Takes the flock of a folder that another process holds (`folder_lock`)."""
    mode = fcntl.LOCK_SH if shared else fcntl.LOCK_EX
    if wait:
        fcntl.flock(fd, mode)
        return
    deadline = time.monotonic() + (_READER_PATIENCE if shared else 0.0)
    while True:
        try:
            fcntl.flock(fd, mode | fcntl.LOCK_NB)
            return
        except BlockingIOError:
            if time.monotonic() >= deadline:
                raise _in_use(folder, argument) from None
            time.sleep(0.01)


def remove_stale_temps(target: str | os.PathLike) -> list[Path]:
    """Removes the temp files that killed writes of `target` left (`write_atomic`'s
    `.NAME.XXXX.tmp` beside it; links as links); returns them. Call it only while no other
    process can be writing `target` (`folder_lock`)."""
    target = Path(target)
    removed = []
    if not target.parent.is_dir():
        return removed
    for path in target.parent.glob(f".{glob_escape(target.name)}.*.tmp"):
        if remove_own_file(path):
            removed.append(path)
    return removed


def glob_escape(name: str) -> str:
    """`name` with glob's special characters taken literally."""
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


def remove_own_file(path: str | os.PathLike) -> bool:
    """Removes `path` when it is a regular file or a link (the link itself: what it points to is
    left); True when it removed something. A folder, a device, a missing path: nothing."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return False
    if not (stat.S_ISREG(mode) or stat.S_ISLNK(mode)):
        return False
    try:
        os.unlink(path)
    except FileNotFoundError:
        return False
    return True



def folder_digest(folder: str | os.PathLike, include=None) -> str:
    """The SHA-256 (hex, first 16 digits) of a folder's files: their relative paths and bytes, in
    sorted order. The same for a copy of the folder anywhere; another for any changed file.

    Args:
      include: the names (files or subfolders) directly in `folder` to hash; None: all.

    Raises:
      FileNotFoundError: naming the folder, when it is not one.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: not a folder")
    digest = hashlib.sha256()
    files = (p for p in folder.rglob("*") if p.is_file()
             and (include is None or p.relative_to(folder).parts[0] in include))
    for path in sorted(files):
        digest.update(path.relative_to(folder).as_posix().encode() + b"\0")
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def read_json(path: str | os.PathLike) -> dict:
    """The JSON object in the file `path` (a config.json, graph.json, meta.json...).

    Raises:
      ValueError: naming `path`, when it is not UTF-8 text, not JSON, nested too deeply for the
        parser, or holds something other than an object.
    """
    path = Path(path)
    try:
        value = json.loads(path.read_bytes().decode("utf-8"))
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text (byte {err.start})") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON: {err.msg} at line {err.lineno} "
                         f"column {err.colno}") from None
    except RecursionError:
        raise ValueError(f"{path}: JSON nested too deeply to read") from None
    if not isinstance(value, dict):
        raise ValueError(f"{path}: expected a JSON object {{...}}, got {type(value).__name__}")
    return value


def read_folder_json(directory: str | os.PathLike, name: str, parse: Callable[[dict], Any],
                     what: str, missing: str = "") -> Any:
    """`parse` of the JSON object in the file `name` of `directory` (a model folder's or a
    workdir's config.json, graph.json...).

    Raises:
      FileNotFoundError: no such file, naming `directory` (and `missing`, a hint).
      ValueError: the file does not read (`read_json`), or `parse` refuses it: naming the file
        and `what` it should hold.
    """
    path = Path(directory) / name
    if not path.is_file():
        raise FileNotFoundError(f"{directory}: no {name}{missing}")
    value = read_json(path)
    try:
        return parse(value)
    except ValueError as err:
        raise ValueError(f"{path}: not a readable {what}: {err}") from None


def read_config_file(directory: str | os.PathLike, parse: Callable[[dict], Any],
                     what: str = "config") -> Any:
    """`parse` of `directory`/config.json (`read_folder_json`)."""
    return read_folder_json(directory, "config.json", parse, what,
                            " (not a jaxgrasp model or workdir)")
