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

import os
import stat
from pathlib import Path

from .files import (RESULT_FORMAT, InputFileError, OutputError, atomic_write_at, create_temp,
                    file_kind, is_resumable, read_our_result, read_regular, same_file, write_all)
from .folder import OutputFolder, clean_stale_temps
from .locks import OutputLock, close_inherited_locks, lock_owner, locked_by_other

__all__ = ["RESULT_FORMAT", "OutputError", "InputFileError", "check_output",
           "atomic_write_text", "OutputLock", "OutputFolder", "read_our_result", "read_regular",
           "write_all", "clean_stale_temps", "close_inherited_locks", "locked_by_other"]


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
            raise OutputError(f"{what} {path} is {file_kind(st.st_mode)}; give the path of a "
                              "regular file (a result JSON file) to write")
        for q in protect:
            if q is not None and same_file(st, q):
                raise OutputError(f"{what} {path} is the input model file {q}; it is never "
                                  "overwritten (not even with --force): choose another path")
        if locked_by_other(p):
            raise OutputError(f"{what} {path} is being written by another hinf-opt run "
                              f"({lock_owner(p)}); wait for it to end or choose another path")
        if not force:
            doc = read_our_result(p)
            if doc is None:
                raise OutputError(f"{what} {path} exists and is not a hinf-opt result file (no "
                                  f"\"format\": \"{RESULT_FORMAT}\"); it is left as it is: "
                                  "choose another path, or pass --force to replace it")
            if not allow_resumable and is_resumable(doc):
                raise OutputError(f"{what} {path} holds an unfinished run (status "
                                  f"'{doc.get('status')}'): continue it with --resume {path}, "
                                  "or pass --force to replace it")
    elif locked_by_other(p):
        raise OutputError(f"{what} {path} is being written by another hinf-opt run "
                          f"({lock_owner(p)}); wait for it to end or choose another path")
    if probe:
        try:
            fd, tmp = create_temp(folder, p.name)
        except OSError as exc:
            raise OutputError(f"{what} {path}: cannot create a file in {folder} "
                              f"({exc.strerror or exc})") from None
        os.close(fd)
        os.unlink(tmp)
    return p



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
        atomic_write_at(dir_fd, p.name, text.encode("utf-8"), check, what, str(path))
    finally:
        os.close(dir_fd)
    return p

