"""Output locations: checked before a run, replaced all at once after it.

* :func:`check_output_file` and :func:`check_output_dir` run before any
  work: the path must be (or become) a regular file / a directory in a
  folder bayes_bw can write to. A device node, a FIFO or a socket is never
  replaced, and a symbolic link given as an output *file* is refused (writing
  through it would let a link in a directory from someone else overwrite a
  file elsewhere; replacing it would silently turn the link into a file).
* :func:`ensure_room` is asked before every HDF5 write (the chain backend,
  ``posterior.nc``): HDF5 does not survive a failed write -- the file is
  left open in a state where closing it crashes the interpreter
  (segmentation fault) -- so a write that would not fit (free space, or the
  per-file size limit of ``ulimit -f``) is refused beforehand with an
  ``OSError`` (ENOSPC / EFBIG) that the command line reports in one line.
* :func:`staged_directory` writes a run directory all or nothing: the files
  go into a hidden staging directory beside the target
  (``.NAME.new-XXXXXX``) and the two are swapped at the end. On Linux the swap
  is one ``renameat2(RENAME_EXCHANGE)`` call, so the target path always holds
  a complete run, the old or the new one; elsewhere it is two renames with
  Ctrl-C deferred in between. An exception or Ctrl-C before the swap removes
  the staging directory and leaves the old run untouched.
* A process killed outright (``kill -9``, a power cut) cannot clean up: its
  staging directory stays beside the target. The names carry the writer's
  process id and host (``.NAME.new-PID@HOST-XXXXXX``), and the next
  :func:`staged_directory` on the same target removes those whose writer is
  no longer running on this host (a directory of a live process, of another
  host, of another user or of another name pattern is left alone).

Files of the old directory that are not run files (:data:`RUN_FILES` is
given by the caller), e.g. an HDF5 backend kept in the run directory, are
carried into the new one: regular files and symbolic links are hard-linked or
re-created in the staging directory before the swap (the old run stays
complete); subdirectories are moved across after it.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import shutil
import signal
import socket
import stat
import tempfile
import threading
from pathlib import Path

__all__ = ["check_output_file", "check_output_dir", "staged_directory", "ensure_room", "remove_abandoned"]

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _nearest_existing(path: Path) -> Path:
    p = path
    while not os.path.lexists(p) and p != p.parent:
        p = p.parent
    return p


def _check_folder(folder: Path, option: str, what: str) -> None:
    """The existing ancestor of ``folder`` is a directory that can be written into."""
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise ValueError(f"{option}: cannot create {what} under {str(base)!r}: it is not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise PermissionError(f"{option}: cannot write {what}: {str(base)!r} is not writable")
    try:  # the permission bits do not tell for root, ACLs, read-only mounts or /proc: try it
        os.rmdir(tempfile.mkdtemp(prefix=".bayes_bw-probe-", dir=base))
    except OSError as exc:
        raise PermissionError(f"{option}: cannot write {what}: {str(base)!r}: {exc.strerror}") from None


def check_output_file(path, option: str = "-o/--output") -> Path:
    """``path`` as an output file: refused unless absent or a regular file, in a writable folder.

    Raises ``ValueError`` for a directory, a symbolic link, a device node, a
    FIFO or a socket, and ``PermissionError`` for an unwritable folder, each
    naming ``option`` and the path.
    """
    path = Path(path)
    if os.path.lexists(path):
        mode = os.lstat(path).st_mode
        if stat.S_ISLNK(mode):
            raise ValueError(f"{option}: {str(path)!r} is a symbolic link; bayes_bw writes only to regular files "
                             "(give the link's target, or remove the link)")
        if stat.S_ISDIR(mode):
            raise ValueError(f"{option}: {str(path)!r} is a directory; give a file name")
        if not stat.S_ISREG(mode):
            kind = ("a FIFO" if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode)
                    else "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else "not a regular file")
            raise ValueError(f"{option}: {str(path)!r} is {kind}; bayes_bw writes only to regular files")
    _check_folder(path.parent, option, f"{str(path)!r}")
    return path


def check_output_dir(path, option: str = "-o/--output") -> Path:
    """``path`` as a run directory: absent or a directory (a link to one is followed), its folder writable.

    The staging directory and the swap need write access to the folder that
    holds the run directory, which is what is checked.
    """
    path = Path(path)
    if path.is_symlink() and path.is_dir():
        path = Path(os.path.realpath(path))
    if os.path.lexists(path) and not path.is_dir():
        raise ValueError(f"{option}: {str(path)!r} exists and is not a directory")
    _check_folder(path.parent, option, f"the run directory {str(path)!r}")
    return path


def ensure_room(path, nbytes: float, what: str) -> None:
    """Raise ``OSError`` (ENOSPC or EFBIG) unless ``nbytes`` more bytes fit in the file ``path``.

    Checked: the free space of its file system (``os.statvfs``, space
    available to the user) and the process's file size limit
    (``RLIMIT_FSIZE``, ``ulimit -f``) against the file's size after the write.
    Callers give a generous estimate (HDF5 adds metadata and chunk slack).
    """
    path = Path(path)
    need = int(nbytes)
    size = path.stat().st_size if path.is_file() else 0
    try:
        import resource

        soft = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    except (ImportError, OSError, ValueError):  # not on POSIX
        soft = None
    if soft is not None and soft != resource.RLIM_INFINITY and size + need > soft:
        raise OSError(errno.EFBIG, f"{what} would exceed the file size limit of {soft} bytes (ulimit -f)", str(path))
    try:
        st = os.statvfs(_nearest_existing(path.parent))
    except (AttributeError, OSError):  # no statvfs (Windows): the write itself reports a full disk
        return
    free = st.f_bavail * st.f_frsize
    if need > free:
        raise OSError(errno.ENOSPC, f"no space left on the device for {what} ({need / 1e6:.2f} MB needed, "
                      f"{free / 1e6:.2f} MB free); earlier files are intact", str(path))


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2``); False when the system cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (22, 38, 95):  # EINVAL, ENOSYS, EOPNOTSUPP: this file system cannot exchange
        return False
    raise OSError(err, os.strerror(err), str(b))


@contextlib.contextmanager
def _no_interrupt():
    """Defer Ctrl-C (main thread only) until the block is done."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    hit = []
    old = signal.signal(signal.SIGINT, lambda *a: hit.append(1))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
        if hit:
            raise KeyboardInterrupt


def _carry_over(old: Path, new: Path, run_files) -> tuple[list[str], list[str]]:
    """Link the old directory's foreign files into ``new``; ``(stale run files, foreign subdirectories)``."""
    stale, subdirs = [], []
    for entry in sorted(os.listdir(old)):
        src, dst = old / entry, new / entry
        if os.path.lexists(dst):
            continue
        if entry in run_files:
            stale.append(entry)
        elif src.is_symlink():
            os.symlink(os.readlink(src), dst)
        elif src.is_dir():
            subdirs.append(entry)
        else:
            try:
                os.link(src, dst)
            except OSError:
                shutil.copy2(src, dst)
    return stale, subdirs


def _writer_tag() -> str:
    """``PID@HOST`` of this process, the host reduced to characters safe in a file name."""
    host = re.sub(r"[^A-Za-z0-9._]", "_", socket.gethostname())[:64] or "host"
    return f"{os.getpid()}@{host}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


def remove_abandoned(target) -> list[str]:
    """Remove the staging directories of ``target`` left by writers that are gone; their names.

    Only directories named ``.NAME.new-PID@HOST-XXXXXX`` or ``.NAME.old-...``,
    owned by this user, written on this host by a process that no longer
    exists, are removed.
    """
    target = Path(target)
    host = _writer_tag().split("@", 1)[1]
    name = re.escape(target.name)
    pattern = re.compile(name.join((r"\.", r"\.(?:new|old)-(\d+)@([A-Za-z0-9._]+)-[A-Za-z0-9_]{6,}")))
    removed = []
    try:
        entries = os.listdir(target.parent)
    except OSError:
        return removed
    for entry in entries:
        m = pattern.fullmatch(entry)
        if m is None or m.group(2) != host or _alive(int(m.group(1))):
            continue
        path = target.parent / entry
        try:
            st = os.lstat(path)
        except OSError:
            continue
        if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid():
            continue
        shutil.rmtree(path, ignore_errors=True)
        removed.append(entry)
    return sorted(removed)


class _Staged:
    """The staging directory of :func:`staged_directory` (``path``) and what the swap removed (``stale``)."""

    def __init__(self, target: Path):
        self.target = target
        self.path = Path(tempfile.mkdtemp(prefix=f".{target.name}.new-{_writer_tag()}-", dir=target.parent))
        os.chmod(self.path, 0o777 & ~_umask())
        self.stale: list[str] = []
        self.swapped = False

    def commit(self, run_files) -> None:
        if not self.target.exists():
            os.rename(self.path, self.target)
            return
        stale, subdirs = _carry_over(self.target, self.path, set(run_files))
        self.stale = [n for n in run_files if n in stale]
        with _no_interrupt():
            if _exchange(self.path, self.target):
                old = self.path
            else:
                old = Path(tempfile.mkdtemp(prefix=f".{self.target.name}.old-{_writer_tag()}-", dir=self.target.parent))
                os.rmdir(old)
                os.rename(self.target, old)
                os.rename(self.path, self.target)
            self.swapped = True
            for d in subdirs:
                os.rename(old / d, self.target / d)
        shutil.rmtree(old, ignore_errors=True)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def staged_directory(target, run_files=()):
    """Yield a staging directory for ``target``; on success swap it in (see the module notes).

    ``run_files``: names that belong to a run; an old directory's run files
    that the new run did not write are dropped (their names end up in the
    yielded object's ``stale``), every other entry is carried over.
    """
    target = check_output_dir(target, "output directory")
    target.parent.mkdir(parents=True, exist_ok=True)
    remove_abandoned(target)
    staged = _Staged(target)
    try:
        yield staged
        staged.commit(run_files)
    except BaseException:
        if not staged.swapped:  # after the swap the staging path holds the old run: keep what is left
            shutil.rmtree(staged.path, ignore_errors=True)
        raise
