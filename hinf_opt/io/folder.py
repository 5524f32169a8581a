"""`OutputFolder`: a folder a command writes several files into, opened once without following
a link, every file reached relative to its descriptor (see `hinf_opt.io.safeio`)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

from .files import OutputError, atomic_write_at, file_kind, read_regular, temp_pattern, write_all

_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | os.O_CLOEXEC


class OutputFolder:
    """A folder that a command writes several files into (the benchmark's OUT, a design
    report's folder), with every rule of `hinf_opt.io.safeio`.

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
            raise OutputError(f"{self.what} {path} is {file_kind(st.st_mode)}, not a folder; give "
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
            raise OutputError(f"{self.what} {f.path} is {file_kind(st.st_mode)}, not a folder; it "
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
            raise OutputError(f"{shown} is {file_kind(st.st_mode)}; it is left as it is (hinf-opt "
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
        atomic_write_at(self.fd, name, data, lambda: self.check_target(name, ours),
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
                raise OutputError(f"output {shown} is {file_kind(st.st_mode)}; it is left as it is")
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
        """Remove temporary files of `atomic_write_at` left by a process that was killed
        while writing ``names`` (a name, a list of names, or None: any name): call it only
        while holding the lock of those files."""
        if isinstance(names, str):
            names = [names]
        pats = [temp_pattern(n) for n in names] if names is not None else [temp_pattern()]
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


