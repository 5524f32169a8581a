"""Writing result files without destroying anything.

* `check_output` runs before a tuning run: the folder exists and is writable, the target is
  absent or a regular file that is a result of ours (its JSON carries ``"format":
  "hinf_opt.result/1"``), never a symbolic link, a device or a protected file (the input model);
  a file that is not ours is replaced only with ``force``.
* `atomic_write_text` writes to a uniquely named temporary file in the target's folder (created
  with ``O_CREAT | O_EXCL | O_NOFOLLOW``, so a planted file or symbolic link is never followed),
  fsyncs it, checks the target again and renames it into place (the folder is fsynced too): a
  reader sees the old file or the new one, never half a file.
* `OutputLock` (``<out>.lock``, an ``flock``) lets one run at a time write a given output: a
  second run on the same ``--out`` is refused at once instead of silently replacing the first
  one's result.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import secrets
import stat
from pathlib import Path

from .errors import HinfOptError

__all__ = ["RESULT_FORMAT", "OutputError", "check_output", "atomic_write_text", "OutputLock",
           "read_our_result"]

RESULT_FORMAT = "hinf_opt.result/1"
_MAX_RESULT_BYTES = 1 << 30  # a result file larger than this is not one of ours
_HELD_LOCKS: dict[str, int] = {}  # lock path -> fd, held by this process


class OutputError(HinfOptError, OSError):
    """An output file that cannot or must not be written."""


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a named pipe"),
                       (stat.S_ISSOCK, "a socket"), (stat.S_ISLNK, "a symbolic link")):
        if test(mode):
            return name
    return "not a regular file"


def read_our_result(path) -> dict | None:
    """The JSON document at ``path`` if it is a result file of ours (format marker), else None.

    Never follows a symbolic link and never reads a non-regular file (a FIFO would block).
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_size > _MAX_RESULT_BYTES:
            return None
        with os.fdopen(fd, "rb", closefd=False) as f:
            head = f.read(1)
            if head.lstrip() not in (b"{", b""):
                return None
            data = head + f.read()
        doc = json.loads(data.decode("utf-8"))
    except (OSError, ValueError):  # includes JSONDecodeError and UnicodeDecodeError
        return None
    finally:
        os.close(fd)
    if isinstance(doc, dict) and doc.get("format") == RESULT_FORMAT:
        return doc
    return None


def _resumable(doc: dict) -> bool:
    return doc.get("status") in ("running", "interrupted") and bool(doc.get("checkpoint"))


def _same_file(st: os.stat_result, other) -> bool:
    try:
        so = os.stat(other)
    except OSError:
        return False
    return (st.st_dev, st.st_ino) == (so.st_dev, so.st_ino)


def check_output(path, *, force: bool = False, protect=(), allow_resumable: bool = True,
                 probe: bool = True, what: str = "output") -> Path:
    """Raise `OutputError` unless ``path`` can be written safely; return it as an absolute path.

    ``protect``: files that are never replaced, even with ``force`` (the input model file).
    ``allow_resumable``: whether a result of ours that holds an unfinished, resumable run
    (status running/interrupted with a checkpoint) may be replaced without ``force``.
    ``probe``: create (and remove) a temporary file in the folder to prove it can be written.
    """
    text = os.fspath(path)
    if not text:
        raise OutputError(f"{what}: no file name given")
    if text.endswith((os.sep, "/")) or os.path.basename(text) in (".", ".."):
        raise OutputError(f"{what} {path} names a folder; give the path of the file to write "
                          f"(e.g. {os.path.join(text, 'result.json')})")
    p = Path(os.path.abspath(text))
    folder = p.parent
    if not folder.is_dir():
        raise OutputError(f"{what} {path}: the folder {folder} does not exist"
                          if not folder.exists() else f"{what} {path}: {folder} is not a folder")
    try:
        st = os.lstat(p)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise OutputError(f"{what} {path}: cannot inspect it ({exc.strerror})") from None
    if st is not None:
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{what} {path} is {_kind(st.st_mode)}; give the path of a "
                              "regular file (a result JSON file) to write")
        for q in protect:
            if q is not None and _same_file(st, q):
                raise OutputError(f"{what} {path} is the input model file {q}; it is never "
                                  "overwritten (not even with --force): choose another path")
        if _locked_by_other(p):
            raise OutputError(f"{what} {path} is being written by another hinf-opt run "
                              f"({_lock_owner(p)}); wait for it to end or choose another path")
        if not force:
            doc = read_our_result(p)
            if doc is None:
                raise OutputError(f"{what} {path} exists and is not a hinf-opt result file (no "
                                  f"\"format\": \"{RESULT_FORMAT}\"); it is left as it is: "
                                  "choose another path, or pass --force to replace it")
            if not allow_resumable and _resumable(doc):
                raise OutputError(f"{what} {path} holds an unfinished run (status "
                                  f"'{doc.get('status')}'): continue it with --resume {path}, "
                                  "or pass --force to replace it")
    elif _locked_by_other(p):
        raise OutputError(f"{what} {path} is being written by another hinf-opt run "
                          f"({_lock_owner(p)}); wait for it to end or choose another path")
    if probe:
        try:
            fd, tmp = _create_temp(folder, p.name)
        except OSError as exc:
            raise OutputError(f"{what} {path}: cannot create a file in {folder} "
                              f"({exc.strerror or exc})") from None
        os.close(fd)
        os.unlink(tmp)
    return p


def _create_temp(folder: Path, name: str) -> tuple[int, Path]:
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    for _ in range(100):
        tmp = folder / f".{name[:180]}.{secrets.token_hex(8)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise OSError(errno.EEXIST, f"no free temporary name in {folder}")


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_text(path, text: str, *, force: bool = False, protect=(),
                      allow_resumable: bool = True, what: str = "output") -> Path:
    """Write ``text`` to ``path`` atomically after `check_output` (see the module docstring)."""
    p = check_output(path, force=force, protect=protect, allow_resumable=allow_resumable,
                     probe=False, what=what)
    try:
        fd, tmp = _create_temp(p.parent, p.name)
    except OSError as exc:
        raise OutputError(f"{what} {path}: cannot create a file in {p.parent} "
                          f"({exc.strerror or exc})") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        # the target may have changed while the run went on: check it again just before
        existed = os.path.lexists(p)
        check_output(p, force=force, protect=protect, allow_resumable=allow_resumable,
                     probe=False, what=what)
        placed = False
        if not existed:  # link() never replaces: a file that appeared meanwhile is kept
            try:
                os.link(tmp, p)
                placed = True
            except FileExistsError:
                check_output(p, force=force, protect=protect, allow_resumable=allow_resumable,
                             probe=False, what=what)
            except OSError:
                pass  # no hard links on this file system: rename below
        if placed:
            os.unlink(tmp)
        else:
            os.replace(tmp, p)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError) and not isinstance(exc, HinfOptError):
            raise OutputError(f"{what} {path}: writing failed ({exc.strerror or exc})") from None
        raise
    _fsync_dir(p.parent)
    return p


# ---- one writer per output ------------------------------------------------------------------
def _lock_path(p) -> Path:
    p = Path(os.path.abspath(os.fspath(p)))
    return p.with_name(p.name + ".lock")


def _lock_owner(p: Path) -> str:
    try:
        text = _lock_path(p).read_text()[:200].strip()
    except OSError:
        return "lock file unreadable"
    return text or "owner unknown"


def _locked_by_other(p: Path) -> bool:
    lp = _lock_path(p)
    if str(lp) in _HELD_LOCKS:
        return False
    try:
        fd = os.open(lp, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError:
        return False
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            return False
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)
    return False


class OutputLock:
    """An exclusive ``flock`` on ``<path>.lock`` for the length of a run (a context manager).

    The lock dies with its process (no stale locks after a crash); the lock file is removed on
    release.  A second run on the same output gets an `OutputError` at once.
    """

    def __init__(self, path):
        self.path = Path(os.path.abspath(os.fspath(path)))
        self.lock_path = _lock_path(self.path)
        self.fd: int | None = None
        self._created = False

    def acquire(self) -> "OutputLock":
        lp = self.lock_path
        for _ in range(20):
            created = False
            try:
                fd = os.open(lp, os.O_RDWR | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
                             | os.O_CLOEXEC, 0o644)
                created = True
            except FileExistsError:
                try:
                    fd = os.open(lp, os.O_RDWR | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
                except OSError as exc:
                    raise OutputError(f"lock file {lp}: cannot open it ({exc.strerror})") \
                        from None
            except OSError as exc:
                raise OutputError(f"lock file {lp}: cannot create it ({exc.strerror})") from None
            try:
                st = os.fstat(fd)
                if not stat.S_ISREG(st.st_mode):
                    raise OutputError(f"lock file {lp} is {_kind(st.st_mode)}; remove it")
                if not created:
                    head = os.pread(fd, 64, 0)
                    if head and not head.startswith(b"hinf-opt"):
                        raise OutputError(f"{lp} exists and is not a hinf-opt lock file; "
                                          "it is left as it is: choose another output path")
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    raise OutputError(f"output {self.path} is being written by another "
                                      f"hinf-opt run ({_lock_owner(self.path)}); wait for it "
                                      "to end or choose another --out") from None
                try:  # the file may have been removed (or replaced) by its previous owner
                    same = (os.stat(lp, follow_symlinks=False).st_ino == st.st_ino)
                except FileNotFoundError:
                    same = False
                if not same:
                    os.close(fd)
                    continue
            except BaseException:
                os.close(fd)
                if created:
                    try:
                        os.unlink(lp)
                    except OSError:
                        pass
                raise
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"hinf-opt run, pid {os.getpid()}\n".encode(), 0)
            self.fd, self._created = fd, created
            _HELD_LOCKS[str(lp)] = fd
            return self
        raise OutputError(f"lock file {lp}: could not be acquired (it keeps changing)")

    def release(self) -> None:
        if self.fd is None:
            return
        _HELD_LOCKS.pop(str(self.lock_path), None)
        try:
            os.unlink(self.lock_path)  # while still holding it: see acquire's inode check
        except OSError:
            pass
        os.close(self.fd)
        self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


def close_inherited_locks() -> None:
    """In a forked worker: close the lock descriptors inherited from the parent, so that the
    lock ends with the parent's run and not with the last worker."""
    for fd in list(_HELD_LOCKS.values()):
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD_LOCKS.clear()
