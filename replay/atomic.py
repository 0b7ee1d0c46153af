"""The one way the tool writes an output: atomically, verified, never clobbering by accident.

:func:`atomic_file` writes a file into a temporary created exclusively (``mkstemp``: an
unpredictable name, ``O_EXCL``, no symlink followed) in the target's directory, flushes and
``fsync``\\ s it, runs the caller's check on it (the MCAP re-opened, the CSV rows counted), then
publishes it under the real name with a no-clobber rename (``renameat2(RENAME_NOREPLACE)``, or
``link`` + ``unlink``) unless ``force``, so of two runs on one output exactly one wins. On any
failure or on SIGTERM, SIGINT or SIGHUP the temporary is removed, the previous output is left
as it was, and a signal ends the process with 128 + its number.

:func:`atomic_directory` builds a directory's files in a private temporary directory and moves
them in: the whole directory in one rename when it does not exist yet, file by file when it
does (only the names this run writes are replaced; nothing else in it is touched).

Both create the missing parent directories of the output (as ``mkdir -p``, and nothing else
outside it) when they start writing, and remove the ones they created if the write fails.

:func:`safe_relative_name` reduces a name taken from a file (an attachment, a topic) to a safe
relative path under the output directory, or refuses it. docs/reliability.md states the
guarantees and the tests that check them.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import shutil
import signal
import stat
import sys
import tempfile
import threading
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path, PurePosixPath
from typing import IO

from replay.console import UserError

#: signals during which a temporary output is removed before the process ends (exit 128 + n)
CLEANUP_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGTERM", "SIGINT", "SIGHUP") if hasattr(signal, name)
)
_RENAME_NOREPLACE = 1
_AT_FDCWD = -100


class OutputError(UserError):
    """An output could not be written; the message names the path and the reason (exit 2)."""


class OutputExistsError(OutputError, FileExistsError):
    """The output exists and ``--force`` was not given (or another run published it first)."""


def _libc_renameat2() -> Callable[..., int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:  # the C library the process runs on (dlopen(NULL)): no search with ldconfig
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_renameat2 = _libc_renameat2()


def rename_noreplace(src: Path, dst: Path) -> None:
    """Rename ``src`` to ``dst``, failing with ``FileExistsError`` if ``dst`` exists (a
    symlink included), atomically: ``renameat2(RENAME_NOREPLACE)``; where the kernel or file
    system lacks it, ``link`` + ``unlink`` for a file, ``mkdir`` + ``rename`` for a directory."""
    if _renameat2 is not None:
        if _renameat2(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), _RENAME_NOREPLACE):
            err = ctypes.get_errno()
            if err not in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP):
                raise OSError(err, os.strerror(err), str(src), None, str(dst))
        else:
            return
    if os.path.isdir(src) and not os.path.islink(src):
        os.mkdir(dst)  # EEXIST if another run was first; rename then replaces only this empty dir
        try:
            os.rename(src, dst)
        except OSError:
            os.rmdir(dst)
            raise
        return
    os.link(src, dst, follow_symlinks=False)
    os.unlink(src)


def _fsync_directory(directory: Path) -> None:
    with contextlib.suppress(OSError):  # not every file system lets a directory be fsync'ed
        fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def _removed_on_signal(cleanup: Callable[[], None], output: Path) -> Iterator[None]:
    """Turn SIGTERM/SIGINT/SIGHUP into ``SystemExit(128 + n)`` after ``cleanup()`` and a line
    naming the output (the outermost one being written) on stderr. Main thread only;
    elsewhere signals keep their handlers and the ``finally`` of the caller runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _writing.append(output)

    def handler(signum: int, frame: object) -> None:
        cleanup()
        name = signal.Signals(signum).name
        sys.stderr.write(f"interrupted ({name}): {_writing[0]} not written\n")
        raise SystemExit(128 + signum)

    previous = {s: signal.signal(s, handler) for s in CLEANUP_SIGNALS}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _writing.pop()


#: the outputs being written by this process, outermost first (for the signal message)
_writing: list[Path] = []


def _reason(exc: OSError) -> str:
    return exc.strerror.lower() if exc.strerror else str(exc)


def check_output(
    path: Path,
    *,
    force: bool,
    inputs: Iterable[Path] = (),
    directory: bool = False,
    same_as_input_ok: bool = False,
) -> Path:
    """Refuse an output early, before any work: it exists without ``force`` (a dangling symlink
    counts), it is a directory where a file is written (or a file where a directory is), it is
    one of ``inputs`` (unless ``same_as_input_ok``: the output then replaces the input only once
    it is complete and checked), or its nearest existing parent is not a writable directory
    (missing parents are created when the output is written: :func:`make_parents`)."""
    path = Path(path)
    exists = os.path.lexists(path)
    if exists and directory and not path.is_dir():
        raise OutputError(f"{path}: exists and is not a directory")
    if exists and not directory and path.is_dir():
        raise OutputError(f"{path}: is a directory (expected a file name)")
    for source in inputs:
        with contextlib.suppress(OSError):
            if exists and os.path.samefile(path, source) and not same_as_input_ok:
                raise OutputError(f"{path}: is the input {source}; write to another file")
    if exists and not force and not directory:
        raise OutputExistsError(f"{path} exists (use --force to overwrite)")
    parent = _existing_parent(path if directory and exists else path.parent)
    if not parent.is_dir():
        raise OutputError(f"{parent}: is not a directory (in the output path {path})")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{parent}: output directory is not writable (permission denied)")
    return path


def _umask() -> int:
    """The process umask, read without changing it where Linux allows (threads may be
    creating files meanwhile), else set and restored."""
    with contextlib.suppress(OSError, ValueError, StopIteration):
        with open("/proc/self/status") as f:
            return int(next(line for line in f if line.startswith("Umask:")).split()[1], 8)
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _existing_parent(path: Path) -> Path:
    path = Path(os.path.abspath(path))
    while not os.path.lexists(path) and path != path.parent:
        path = path.parent
    return path


def make_parents(directory: Path) -> list[Path]:
    """Create ``directory`` and its missing parents (as ``mkdir -p``); return the ones this
    call created, outermost first (for :func:`remove_made`). :class:`OutputError` naming the
    directory if one cannot be made (a file or a dangling symlink in the way, no permission)."""
    missing = []
    path = Path(os.path.abspath(directory))
    while not os.path.lexists(path) and path != path.parent:
        missing.append(path)
        path = path.parent
    made: list[Path] = []
    for folder in reversed(missing):
        try:
            os.mkdir(folder)
        except FileExistsError:  # made meanwhile by another run: not ours to remove
            if folder.is_dir():
                continue
            remove_made(made)
            raise OutputError(f"{folder}: exists and is not a directory") from None
        except OSError as exc:
            remove_made(made)
            raise OutputError(f"{folder}: cannot create the directory ({_reason(exc)})") from None
        made.append(folder)
    return made


def remove_made(made: list[Path]) -> None:
    """Remove the directories :func:`make_parents` created, innermost first, each only if it
    is still empty."""
    for folder in reversed(made):
        with contextlib.suppress(OSError):
            os.rmdir(folder)


class AtomicFile:
    """The temporary of :func:`atomic_file`: ``file``, open for writing (binary, or text in
    UTF-8 with ``newline=""``)."""

    def __init__(self, file: IO) -> None:
        self.file = file


@contextlib.contextmanager
def atomic_file(
    path: Path,
    *,
    force: bool = False,
    verify: Callable[[Path], object] | None = None,
    text: bool = False,
) -> Iterator[AtomicFile]:
    """Write ``path`` atomically: yields an :class:`AtomicFile` on a fresh temporary in the
    same directory; on a clean exit it is flushed, fsync'ed, checked by ``verify(temp)`` (any
    exception: not published) and renamed to ``path`` (no-clobber unless ``force``).

    Missing parent directories are created (:func:`make_parents`) and removed again on failure.
    Raises :class:`OutputExistsError` or :class:`OutputError` (path and OS reason); on any
    failure the temporary is removed and a previous ``path`` is untouched.
    """
    path = Path(path)
    directory = path.parent
    if path.is_dir():
        raise OutputError(f"{path}: is a directory (expected a file name)")
    if not force and os.path.lexists(path):
        raise OutputExistsError(f"{path} exists (use --force to overwrite)")
    made = make_parents(directory)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as exc:
        remove_made(made)
        reason = _reason(exc)
        raise OutputError(f"{directory}: cannot create the output {path.name} ({reason})") from None
    temp = Path(name)
    if hasattr(os, "fchmod"):  # POSIX: the mode a plain open() would give
        os.fchmod(fd, 0o666 & ~_umask())
    identity = os.fstat(fd)[stat.ST_INO], os.fstat(fd)[stat.ST_DEV]
    published = False

    def remove() -> None:
        with contextlib.suppress(OSError):
            os.unlink(temp)
        if not published:
            remove_made(made)

    file: IO = (
        open(fd, "w", encoding="utf-8", newline="", closefd=True)
        if text
        else open(fd, "wb", closefd=True)
    )
    try:
        with _removed_on_signal(remove, path):
            try:
                with file:
                    yield AtomicFile(file)
                    file.flush()
                    os.fsync(file.fileno())
                _check(temp, path, identity, verify)
                _publish(temp, path, force)
                published = True
            except OutputError:
                raise
            except OSError as exc:
                shown = path if exc.filename in (None, str(temp), temp) else exc.filename
                raise OutputError(
                    f"{shown}: cannot write ({_reason(exc)}); nothing written"
                ) from exc
    finally:
        remove()
    _fsync_directory(directory)


def _verify(verify: Callable[[Path], object] | None, temp: Path, path: Path, what: str) -> None:
    """Run the caller's check on the temporary; a failure names the real output path."""
    if verify is None:
        return
    try:
        verify(temp)
    except (ValueError, OSError) as exc:
        reason = str(exc).replace(str(temp), str(path))
        raise OutputError(f"{path}: {what} failed its check ({reason})") from exc


def _check(
    temp: Path, path: Path, identity: tuple[int, int], verify: Callable[[Path], object] | None
) -> None:
    st = os.lstat(temp)
    if (st.st_ino, st.st_dev) != identity or not stat.S_ISREG(st.st_mode):
        raise OutputError(f"{path}: the temporary output was replaced during the write")
    _verify(verify, temp, path, "the written file")


def _publish(temp: Path, path: Path, force: bool) -> None:
    if force:
        if path.is_dir() and not path.is_symlink():
            raise OutputError(f"{path}: is a directory (expected a file name)")
        os.replace(temp, path)  # a symlink at ``path`` is replaced, its target left alone
        return
    _rename_new(temp, path)


def _rename_new(temp: Path, path: Path) -> None:
    """Rename ``temp`` to ``path`` only if ``path`` does not exist (one of two runs wins)."""
    try:
        rename_noreplace(temp, path)
    except FileExistsError:
        raise OutputExistsError(
            f"{path} exists (written by another run?); use --force to overwrite"
        ) from None


@contextlib.contextmanager
def atomic_directory(
    path: Path,
    names: Iterable[str],
    *,
    force: bool = False,
    verify: Callable[[Path], object] | None = None,
) -> Iterator[Path]:
    """Build the files ``names`` (relative, ``/``-separated, e.g. ``inputs/mag/mag.csv``) of
    the directory ``path``: yields a private temporary directory to write them into; on a
    clean exit each is fsync'ed, ``verify(temp_dir)`` runs, and they are moved into ``path``.

    A missing ``path`` (its missing parents are created: :func:`make_parents`, and removed
    again on failure) is published whole by one no-clobber rename. An
    existing ``path`` keeps every other file: without ``force`` any of ``names`` already there
    is an :class:`OutputExistsError` (checked before the caller writes anything); with it,
    those names are replaced one by one. On failure or signal the temporary goes, nothing of
    ``path`` changes.
    """
    path = Path(path)
    names = [str(safe_relative_name(n, max_parts=3)) for n in names]
    if os.path.lexists(path) and not path.is_dir():
        raise OutputError(f"{path}: exists and is not a directory")
    existing = path.is_dir()
    if existing:
        _check_folders(path, names)
    if existing and not force:
        taken = [n for n in names if os.path.lexists(path / n)]
        if taken:
            raise OutputExistsError(f"{path / taken[0]} exists (use --force to overwrite)")
    parent = path if existing else Path(os.path.abspath(path)).parent
    made = [] if existing else make_parents(parent)
    try:
        temp = Path(tempfile.mkdtemp(prefix=f".{path.resolve().name or 'out'}.", dir=parent))
    except OSError as exc:
        remove_made(made)
        raise OutputError(f"{parent}: cannot write the output ({_reason(exc)})") from exc
    published = False

    def remove() -> None:
        shutil.rmtree(temp, ignore_errors=True)
        if not published:
            remove_made(made)

    try:
        with _removed_on_signal(remove, path):
            try:
                yield temp
                for n in names:
                    _fsync_file(temp / n)
                _verify(verify, temp, path, "an output")
                if existing:
                    _move_files(temp, path, names, force)
                else:
                    os.chmod(temp, 0o777 & ~_umask())
                    _rename_new(temp, path)
                published = True
            except OutputError:
                raise
            except OSError as exc:
                name = exc.filename if exc.filename is not None else path
                message = str(name).replace(str(temp), str(path))
                raise OutputError(f"{message}: cannot write ({_reason(exc)})") from exc
    finally:
        remove()
    _fsync_directory(path)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _check_folders(path: Path, names: list[str]) -> None:
    """The subfolders of ``names`` under an existing ``path`` are real directories or absent
    (a symlink there would lead the files elsewhere)."""
    for folder in sorted({str(p) for n in names for p in PurePosixPath(n).parents[:-1]}):
        sub = path / folder
        if sub.is_symlink() or (sub.exists() and not sub.is_dir()):
            raise OutputError(f"{sub}: exists and is not a directory")


def _move_files(temp: Path, path: Path, names: list[str], force: bool) -> None:
    _check_folders(path, names)
    for n in names:
        target = path / n
        for folder in reversed(PurePosixPath(n).parents[:-1]):
            (path / folder).mkdir(exist_ok=True)
        if force:
            if target.is_dir() and not target.is_symlink():
                raise OutputError(f"{target}: is a directory (expected a file name)")
            os.replace(temp / n, target)
        else:
            try:
                rename_noreplace(temp / n, target)
            except FileExistsError:
                raise OutputExistsError(
                    f"{target} exists (written by another run?); use --force to overwrite"
                ) from None


def safe_relative_name(name: str, *, max_parts: int = 1, what: str = "name") -> PurePosixPath:
    """``name`` (taken from a file) as a relative path of at most ``max_parts`` components, or
    ``ValueError``: empty, NUL or control characters, a backslash, an absolute path or drive,
    an empty, ``.`` or ``..`` component, or more components than allowed."""
    problem = None
    if not name:
        problem = "is empty"
    elif any(ord(c) < 32 or ord(c) == 127 for c in name):
        problem = "contains a NUL or control character"
    elif "\\" in name:
        problem = "contains a backslash"
    elif name.startswith("/") or (len(name) > 1 and name[1] == ":"):
        problem = "is an absolute path"
    else:
        parts = name.split("/")
        if any(p in ("", ".", "..") for p in parts):
            problem = "has an empty, '.' or '..' component"
        elif len(parts) > max_parts:
            problem = f"has more than {max_parts} path component(s)"
    if problem is not None:
        raise ValueError(f"{what} {name!r} {problem}: refused")
    return PurePosixPath(name)
