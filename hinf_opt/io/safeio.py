"""Writing result files without destroying anything; reading inputs without being fooled.

One path for every writer of user files (``tune``'s result, ``bench``'s folder, ``report``'s
folder):

* `check_output` runs before a tuning run: the folder exists and is writable, the target is
  absent or a regular file that is a result of ours (its JSON carries ``"format":
  "hinf_opt.result/1"``), never a symbolic link, a device or a protected file (the input model);
  a file that is not ours is replaced only with ``force``.
* `atomic_write_text` (and `OutputFolder.write`) write to a uniquely named temporary file in the
  target's folder (created with ``O_CREAT | O_EXCL | O_NOFOLLOW``, so a planted file or symbolic
  link is never followed), write every byte (`write_all`: a short write is continued, a full
  disk is an error), fsync it, check the target again and link or rename it into place (the
  folder is fsynced too): a reader sees the old file or the new one, never half a file; on a
  failure the temporary file is removed and the old file is intact.
* `OutputFolder`: a folder opened once without following a link, every file and sub-folder
  of it reached relative to that descriptor; `OutputFolder.append` adds a record all or
  nothing (a failed write is cut back off the file).
* `OutputLock` (``<out>.lock``, an ``flock``) lets one run at a time write a given output: a
  second run on the same ``--out`` is refused at once instead of silently replacing the first
  one's result.  Taking it removes the temporary files a killed writer left behind.
* `read_regular` reads an input: only a regular file (a FIFO or ``/dev/zero`` is refused
  without blocking), at most a given number of bytes.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import re
import secrets
import stat
from pathlib import Path

from ..errors import HinfOptError

__all__ = ["RESULT_FORMAT", "OutputError", "InputFileError", "check_output",
           "atomic_write_text", "OutputLock", "OutputFolder", "read_our_result", "read_regular",
           "write_all", "clean_stale_temps"]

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
        if locked_by_other(p):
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
    elif locked_by_other(p):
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


def _temp_name(name: str) -> str:
    return f".{name[:180]}.{secrets.token_hex(8)}.tmp"


def _temp_pattern(name: str | None = None):
    """The names `_temp_name` draws (for ``name``, or for any name)."""
    stem = re.escape(name[:180]) if name is not None else r".+"
    return re.compile(rf"^\.{stem}\.[0-9a-f]{{16}}\.tmp$")


def _create_temp(folder, name: str, dir_fd: int | None = None) -> tuple[int, Path]:
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    for _ in range(100):
        tmp = _temp_name(name)
        try:
            if dir_fd is None:
                return os.open(Path(folder) / tmp, flags, 0o666), Path(folder) / tmp
            return os.open(tmp, flags, 0o666, dir_fd=dir_fd), Path(tmp)
        except FileExistsError:
            continue
    raise OSError(errno.EEXIST, f"no free temporary name in {folder}")


def _fsync_dir(folder: Path | None = None, dir_fd: int | None = None) -> None:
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


def _atomic_write_at(dir_fd: int, name: str, data: bytes, check, what: str,
                     shown: str) -> None:
    """The one atomic write: a fresh temporary file in the folder ``dir_fd`` (``O_EXCL |
    O_NOFOLLOW``), every byte written and fsynced, ``check()`` again (it raises when the
    target must not be replaced), then linked (when the target is absent: ``link`` never
    replaces a file that appeared meanwhile) or renamed into place, and the folder fsynced.
    On any failure the temporary file is removed and the target is as it was."""
    try:
        fd, tmp = _create_temp(shown, name, dir_fd=dir_fd)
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
    _fsync_dir(dir_fd=dir_fd)


def atomic_write_text(path, text: str, *, force: bool = False, protect=(),
                      allow_resumable: bool = True, what: str = "output") -> Path:
    """Write ``text`` to ``path`` atomically after `check_output` (see the module docstring)."""
    p = check_output(path, force=force, protect=protect, allow_resumable=allow_resumable,
                     probe=False, what=what)
    try:
        dir_fd = os.open(p.parent, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError as exc:
        raise OutputError(f"{what} {path}: cannot open its folder ({exc.strerror})") from None

    def check() -> bool:  # the target may have changed while the run went on
        check_output(p, force=force, protect=protect, allow_resumable=allow_resumable,
                     probe=False, what=what)
        return not os.path.lexists(p)

    try:
        _atomic_write_at(dir_fd, p.name, text.encode("utf-8"), check, what, str(path))
    finally:
        os.close(dir_fd)
    return p


# ---- reading what we are given ---------------------------------------------------------------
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
                                 f"is {_kind(st.st_mode)}, not a regular file")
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


# ---- a folder of ours ------------------------------------------------------------------------
_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC


class OutputFolder:
    """A folder that a command writes several files into (the benchmark's OUT, a design
    report's folder), with every rule of this module.

    The folder is opened once, without following a symbolic link (``O_NOFOLLOW |
    O_DIRECTORY``; its parent folders are the user's path and are created when missing), and
    every later operation is relative to that descriptor: a link planted in place of the
    folder, of a sub-folder (``figures/``) or of a file is never followed, a dangling link
    never creates a file elsewhere.  `write` is `atomic_write_text`'s atomic write; `append`
    adds a record all or nothing."""

    def __init__(self, path, *, create: bool = True, what: str = "output folder"):
        self.path = Path(os.path.abspath(os.fspath(path)))
        self.what = what
        self.fd = self._open(self.path, create)

    def _open(self, path: Path, create: bool) -> int:
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            st = None
        except OSError as exc:
            raise OutputError(f"{self.what} {path}: cannot inspect it ({exc.strerror})") \
                from None
        if st is not None and not stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{self.what} {path} is {_kind(st.st_mode)}, not a folder; give "
                              "a new folder or one hinf-opt wrote (a symbolic link is not "
                              "followed)")
        if st is None:
            if not create:
                raise OutputError(f"{self.what} {path} does not exist")
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                os.mkdir(path)
            except FileExistsError:
                pass
            except OSError as exc:
                raise OutputError(f"{self.what} {path}: cannot create it "
                                  f"({exc.strerror or exc})") from None
        try:
            return os.open(path, _DIR_FLAGS)
        except OSError as exc:
            raise OutputError(f"{self.what} {path}: cannot open it as a folder "
                              f"({exc.strerror or exc}; a symbolic link is not followed)") \
                from None

    # sub-folders ------------------------------------------------------------------------------
    def sub(self, name: str, *, create: bool = True) -> "OutputFolder":
        """The sub-folder ``name`` (created when missing), opened relative to this one."""
        f = object.__new__(OutputFolder)
        f.path, f.what = self.path / name, self.what
        st = self.entry(name)
        if st is not None and not stat.S_ISDIR(st.st_mode):
            raise OutputError(f"{self.what} {f.path} is {_kind(st.st_mode)}, not a folder; it "
                              "is left as it is (a symbolic link is not followed)")
        if st is None:
            if not create:
                raise OutputError(f"{self.what} {f.path} does not exist")
            try:
                os.mkdir(name, dir_fd=self.fd)
            except FileExistsError:
                pass
            except OSError as exc:
                raise OutputError(f"{self.what} {f.path}: cannot create it "
                                  f"({exc.strerror or exc})") from None
        try:
            f.fd = os.open(name, _DIR_FLAGS, dir_fd=self.fd)
        except OSError as exc:
            raise OutputError(f"{self.what} {f.path}: cannot open it as a folder "
                              f"({exc.strerror or exc}; a symbolic link is not followed)") \
                from None
        return f

    # looking ------------------------------------------------------------------------------------
    def entry(self, name: str) -> os.stat_result | None:
        """``lstat`` of an entry (None: absent)."""
        try:
            return os.stat(name, dir_fd=self.fd, follow_symlinks=False)
        except FileNotFoundError:
            return None
        except OSError as exc:
            raise OutputError(f"{self.what} {self.path / name}: cannot inspect it "
                              f"({exc.strerror})") from None

    def names(self) -> list[str]:
        return sorted(os.listdir(self.fd))

    def read(self, name: str, *, limit: int, what: str = "file") -> bytes:
        """A regular file's bytes (no link followed, no FIFO opened, at most ``limit``)."""
        return read_regular(name, limit=limit, what=what, follow=False, dir_fd=self.fd)

    def head(self, name: str, n: int = 65536) -> bytes | None:
        """The first ``n`` bytes of a regular file (None: absent, a link or not regular)."""
        try:
            fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC,
                         dir_fd=self.fd)
        except OSError:
            return None
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                return None
            return os.pread(fd, n, 0)
        except OSError:
            return None
        finally:
            os.close(fd)

    # writing ------------------------------------------------------------------------------------
    def check_target(self, name: str, ours=None) -> bool:
        """Raise `OutputError` unless ``name`` may be written: absent (True) or a regular file
        (False) that ``ours(first bytes)`` accepts (when given).  Links, folders, devices and
        FIFOs are never replaced."""
        st = self.entry(name)
        if st is None:
            return True
        shown = self.path / name
        if not stat.S_ISREG(st.st_mode):
            raise OutputError(f"{shown} is {_kind(st.st_mode)}; it is left as it is (hinf-opt "
                              "writes only regular files and never follows a link): remove it "
                              "or choose another folder")
        if ours is not None and not ours(self.head(name) or b""):
            raise OutputError(f"{shown} exists and was not written by hinf-opt; it is left as "
                              "it is: remove it or choose another folder")
        return False

    def write(self, name: str, data: bytes | str, *, ours=None) -> Path:
        """Write ``data`` to ``name`` atomically (see `check_target` for what may be
        replaced)."""
        if isinstance(data, str):
            data = data.encode("utf-8")
        _atomic_write_at(self.fd, name, data, lambda: self.check_target(name, ours),
                         "output", str(self.path / name))
        return self.path / name

    def create(self, name: str, data: bytes) -> bool:
        """Create ``name`` with ``data`` unless it exists (False then); never through a link."""
        try:
            fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW
                         | os.O_CLOEXEC, 0o644, dir_fd=self.fd)
        except FileExistsError:
            return False
        except OSError as exc:
            raise OutputError(f"output {self.path / name}: cannot create it "
                              f"({exc.strerror or exc})") from None
        try:
            write_all(fd, data)
            os.fsync(fd)
        except OSError as exc:
            os.close(fd)
            fd = None
            try:
                os.unlink(name, dir_fd=self.fd)
            except OSError:
                pass
            raise OutputError(f"output {self.path / name}: writing failed "
                              f"({exc.strerror or exc})") from None
        finally:
            if fd is not None:
                os.close(fd)
        return True

    def append(self, name: str, data: bytes, *, create: bool = True) -> None:
        """Append ``data`` (one record) to the regular file ``name``, all or nothing: every
        byte is written and fsynced, or the file is cut back to its size before and
        `OutputError` says why (a full disk: the record was not stored)."""
        shown = self.path / name
        flags = os.O_WRONLY | os.O_APPEND | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK | \
            (os.O_CREAT if create else 0)
        try:
            fd = os.open(name, flags, 0o644, dir_fd=self.fd)
        except OSError as exc:
            raise OutputError(f"output {shown}: cannot open it for appending "
                              f"({exc.strerror or exc}; a symbolic link is not followed)") \
                from None
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise OutputError(f"output {shown} is {_kind(st.st_mode)}; it is left as it is")
            size = st.st_size
            try:
                write_all(fd, data)
                os.fsync(fd)
            except OSError as exc:
                try:
                    os.ftruncate(fd, size)
                    os.fsync(fd)
                    state = "the file is as it was"
                except OSError as exc2:
                    state = (f"and cutting it back to its {size} bytes failed too "
                             f"({exc2.strerror or exc2}): its last line is partial")
                raise OutputError(f"output {shown}: appending a record failed "
                                  f"({exc.strerror or exc}); the record was not stored and "
                                  f"{state}") from None
        finally:
            os.close(fd)

    def truncate(self, name: str, size: int) -> None:
        fd = os.open(name, os.O_WRONLY | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK,
                     dir_fd=self.fd)
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise OutputError(f"output {self.path / name} is not a regular file")
            os.ftruncate(fd, size)
            os.fsync(fd)
        finally:
            os.close(fd)

    def remove(self, name: str) -> None:
        """Remove the regular file ``name`` (a link or anything else is left alone)."""
        st = self.entry(name)
        if st is not None and stat.S_ISREG(st.st_mode):
            os.unlink(name, dir_fd=self.fd)

    def clean_temps(self, names=None) -> list[str]:
        """Remove temporary files of `_atomic_write_at` left by a process that was killed
        while writing ``names`` (a name, a list of names, or None: any name): call it only
        while holding the lock of those files."""
        if isinstance(names, str):
            names = [names]
        pats = [_temp_pattern(n) for n in names] if names is not None else [_temp_pattern()]
        gone = []
        for n in os.listdir(self.fd):
            if any(p.match(n) for p in pats):
                st = self.entry(n)
                if st is not None and stat.S_ISREG(st.st_mode):
                    try:
                        os.unlink(n, dir_fd=self.fd)
                        gone.append(n)
                    except OSError:
                        pass
        return gone

    def close(self) -> None:
        if getattr(self, "fd", None) is not None:
            os.close(self.fd)
            self.fd = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


def clean_stale_temps(path) -> list[str]:
    """Remove the temporary files a killed writer of ``path`` left in its folder (call it
    while holding ``path``'s `OutputLock`)."""
    p = Path(os.path.abspath(os.fspath(path)))
    try:
        dir_fd = os.open(p.parent, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError:
        return []
    f = object.__new__(OutputFolder)
    f.path, f.what, f.fd = p.parent, "output folder", dir_fd
    try:
        return f.clean_temps(p.name)
    finally:
        f.close()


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


def locked_by_other(p: Path) -> bool:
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
                    raise OutputError(f"lock file {lp}: " + (
                        "is a symbolic link; it is left as it is: remove it"
                        if exc.errno == errno.ELOOP else f"cannot open it ({exc.strerror})")) \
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
