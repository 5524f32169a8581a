"""The pieces every safe writer and reader of `hinf_opt.io.safeio` is made of: the errors, the
result marker, the one atomic write (a fresh temporary file, opened exclusive and not following a link,
every byte written and fsynced, linked or renamed into place) and the reading of regular files only."""

from __future__ import annotations

import errno
import json
import os
import re
import secrets
import stat
from pathlib import Path

from ..errors import HinfOptError


RESULT_FORMAT = "hinf_opt.result/1"
_MAX_RESULT_BYTES = 1 << 30  # a result file larger than this is not one of ours

class OutputError(HinfOptError, OSError):
    """An output file that cannot or must not be written."""


def file_kind(mode: int) -> str:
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


def is_resumable(doc: dict) -> bool:
    return doc.get("status") in ("running", "interrupted") and bool(doc.get("checkpoint"))


def same_file(st: os.stat_result, other) -> bool:
    try:
        so = os.stat(other)
    except OSError:
        return False
    return (st.st_dev, st.st_ino) == (so.st_dev, so.st_ino)



def temp_name(name: str) -> str:
    return f".{name[:180]}.{secrets.token_hex(8)}.tmp"


def temp_pattern(name: str | None = None):
    """The names `temp_name` draws (for ``name``, or for any name)."""
    stem = re.escape(name[:180]) if name is not None else r".+"
    return re.compile(rf"^\.{stem}\.[0-9a-f]{{16}}\.tmp$")


def create_temp(folder, name: str, dir_fd: int | None = None) -> tuple[int, Path]:
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    for _ in range(100):
        tmp = temp_name(name)
        try:
            if dir_fd is None:
                return os.open(Path(folder) / tmp, flags, 0o666), Path(folder) / tmp
            return os.open(tmp, flags, 0o666, dir_fd=dir_fd), Path(tmp)
        except FileExistsError:
            continue
    raise OSError(errno.EEXIST, f"no free temporary name in {folder}")


def fsync_dir(folder: Path | None = None, dir_fd: int | None = None) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC) if dir_fd is None \
            else os.dup(dir_fd)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_all(fd: int, data: bytes) -> None:
    """``os.write`` until every byte is written: a short write is continued, a write that
    writes nothing (a full disk) raises ``OSError(ENOSPC)``; never returns having written
    part of ``data`` without saying so."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        if n <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        view = view[n:]


def atomic_write_at(dir_fd: int, name: str, data: bytes, check, what: str,
                     shown: str) -> None:
    """The one atomic write: a fresh temporary file in the folder ``dir_fd`` (``O_EXCL |
    O_NOFOLLOW``), every byte written and fsynced, ``check()`` again (it raises when the
    target must not be replaced), then linked (when the target is absent: ``link`` never
    replaces a file that appeared meanwhile) or renamed into place, and the folder fsynced.
    On any failure the temporary file is removed and the target is as it was."""
    try:
        fd, tmp = create_temp(shown, name, dir_fd=dir_fd)
    except OSError as exc:
        raise OutputError(f"{what} {shown}: cannot create a file in its folder "
                          f"({exc.strerror or exc})") from None
    tmp = os.fspath(tmp)
    try:
        try:
            write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        absent = check()
        placed = False
        if absent:
            try:
                os.link(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
                placed = True
            except FileExistsError:
                check()  # a file appeared meanwhile: replace it only if we may
            except OSError as exc:
                if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK,
                                     errno.ENOSYS):
                    raise
                # no hard links on this file system: rename below
        if placed:
            os.unlink(tmp, dir_fd=dir_fd)
        else:
            os.replace(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
    except BaseException as exc:
        try:
            os.unlink(tmp, dir_fd=dir_fd)
        except OSError:
            pass
        if isinstance(exc, OSError) and not isinstance(exc, HinfOptError):
            raise OutputError(f"{what} {shown}: writing failed ({exc.strerror or exc}); "
                              "it is as it was") from None
        raise
    fsync_dir(dir_fd=dir_fd)



class InputFileError(HinfOptError, OSError):
    """An input file that is not a regular file, or too large to be what it claims.
    ``reason``: the message without the file's name."""

    def __init__(self, err: int | None, what: str, path, reason: str):
        super().__init__(f"{what} {path}{'' if reason.startswith(' ') else ': '}"
                         f"{reason.strip()}" if not reason.startswith("is ") else
                         f"{what} {path} {reason}")
        self.message = self.args[0]
        self.errno, self.reason, self.filename = err, reason.strip(), os.fspath(path)

    def __str__(self) -> str:
        return self.message


def read_regular(path, *, limit: int, what: str = "file", follow: bool = True,
                 dir_fd: int | None = None) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    A FIFO, a device (``/dev/zero``), a socket or a folder is refused without blocking (the
    file is opened ``O_NONBLOCK`` and checked with ``fstat`` before anything is read); so is
    a file larger than ``limit`` (checked again while reading: a file that grows).  With
    ``follow=False`` a symbolic link is refused too."""
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | (0 if follow else os.O_NOFOLLOW)
    shown = os.fspath(path)
    try:
        fd = os.open(path, flags) if dir_fd is None else os.open(path, flags, dir_fd=dir_fd)
    except FileNotFoundError:
        raise InputFileError(errno.ENOENT, what, shown, "no such file") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP and not follow:
            raise InputFileError(exc.errno, what, shown, "is a symbolic link; it is not "
                                 "followed") from None
        raise InputFileError(exc.errno, what, shown,
                             f"cannot open it ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise InputFileError(errno.EINVAL, what, shown,
                                 f"is {file_kind(st.st_mode)}, not a regular file")
        if st.st_size > limit:
            raise InputFileError(errno.EFBIG, what, shown,
                                 f"is {st.st_size} bytes, more than the {limit} read at most")
        chunks, size = [], 0
        while True:
            b = os.read(fd, min(1 << 20, limit + 1 - size))
            if not b:
                break
            chunks.append(b)
            size += len(b)
            if size > limit:
                raise InputFileError(errno.EFBIG, what, shown,
                                     f"grew past {limit} bytes while it was read")
        return b"".join(chunks)
    except InputFileError:
        raise
    except OSError as exc:
        raise InputFileError(exc.errno, what, shown,
                             f"cannot read it ({exc.strerror or exc})") from None
    finally:
        os.close(fd)

