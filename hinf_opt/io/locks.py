"""One writer per output: `OutputLock` (an ``flock`` on ``<out>.lock`` for the length of a run) and
the test of another run's lock (see `hinf_opt.io.safeio`)."""

from __future__ import annotations

import errno
import fcntl
import os
import stat
from pathlib import Path

from .files import OutputError, file_kind
from .folder import clean_stale_temps

_HELD_LOCKS: dict[str, int] = {}  # lock path -> fd, held by this process


def lock_path(p) -> Path:
    p = Path(os.path.abspath(os.fspath(p)))
    return p.with_name(p.name + ".lock")


def lock_owner(p: Path) -> str:
    try:
        text = lock_path(p).read_text()[:200].strip()
    except OSError:
        return "lock file unreadable"
    return text or "owner unknown"


def locked_by_other(p: Path) -> bool:
    lp = lock_path(p)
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
        self.lock_path = lock_path(self.path)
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
                    raise OutputError(f"lock file {lp}: " + (
                        "is a symbolic link; it is left as it is: remove it"
                        if exc.errno == errno.ELOOP else f"cannot open it ({exc.strerror})")) \
                        from None
            except OSError as exc:
                raise OutputError(f"lock file {lp}: cannot create it ({exc.strerror})") from None
            try:
                st = os.fstat(fd)
                if not stat.S_ISREG(st.st_mode):
                    raise OutputError(f"lock file {lp} is {file_kind(st.st_mode)}; remove it")
                if not created:
                    head = os.pread(fd, 64, 0)
                    if head and not head.startswith(b"hinf-opt"):
                        raise OutputError(f"{lp} exists and is not a hinf-opt lock file; "
                                          "it is left as it is: choose another output path")
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    raise OutputError(f"output {self.path} is being written by another "
                                      f"hinf-opt run ({lock_owner(self.path)}); wait for it "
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
            clean_stale_temps(self.path)  # a writer killed mid-write left them: ours now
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

