"""Crash-safe file writes: write a temporary sibling, fsync, then rename over the target."""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import tempfile

_log = logging.getLogger(__name__)


def _fsync_dir(directory):
    # Directory fsync makes the rename itself durable; not every platform allows opening a dir,
    # and some file systems refuse fsync on one (EINVAL). Any other failure (EIO: the disk lost
    # the write) means the rename may not survive a power cut: it is raised, not acknowledged.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        if os.name == "nt":  # Windows cannot open a folder this way: nothing to sync
            return
        raise
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno not in (errno.EINVAL, errno.ENOTSUP):
            raise OSError(e.errno, f"cannot make the rename durable in {os.fspath(directory)}: "
                                   f"{e.strerror}") from e
        _log.debug("fsync of directory %s not supported", directory)
    finally:
        os.close(fd)


def _umask():
    # Read without changing it where the kernel says it: os.umask() sets the
    # process-wide mask, a race with threads that create files meanwhile.
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_TMP_SUFFIX = ".tmp"


@contextlib.contextmanager
def atomic_write(path, mode="wb"):
    """Open a temporary file that replaces ``path`` only if the block completes.

    The file is created in the destination's directory (so :func:`os.replace` is atomic), flushed
    and fsynced on success, renamed over ``path`` and the directory is fsynced. If the block raises,
    or the process dies, the destination keeps its old content (or stays absent).

    Parameters
    ----------
    path : str or os.PathLike
        Destination file.
    mode : {"wb", "w"}
        Binary or text mode.

    Yields
    ------
    file object
        The open temporary file.

    Raises
    ------
    ValueError
        If ``mode`` is not a write mode.

    Examples
    --------
    >>> import tempfile, os
    >>> p = os.path.join(tempfile.mkdtemp(), "a.txt")
    >>> with atomic_write(p, "w") as f:
    ...     _ = f.write("ok")
    >>> open(p).read()
    'ok'
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"mode must be 'wb' or 'w', got {mode!r}")
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=_TMP_SUFFIX,
                               dir=directory)
    try:
        # mkstemp makes the file owner-only; give it the mode open() would (0666 less umask)
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(directory)


def ensure_writable_dir(path):
    """Create ``path`` (and its parents) if missing and check that a file can be created in it.

    Raises
    ------
    OSError
        Naming the folder: it is a file, cannot be created, or is not writable (read-only disk,
        permissions).
    """
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-test-"):
            pass
    except OSError as e:
        raise OSError(e.errno, f"cannot write in {os.fspath(path)}: {e.strerror or e}") from None


def remove_stale_temporaries(folder):
    """Remove what a killed writer left in ``folder``: :func:`atomic_write`'s temporary files
    (a SIGKILL skips their clean-up). Only for a folder whose writers are excluded meanwhile
    (its lock held): a live writer's file would go too. :func:`ensure_writable_dir`'s test
    files stay: a writer makes them before it takes the lock. Returns the number removed."""
    removed = 0
    for entry in os.scandir(folder):
        name = entry.name
        if name.startswith(".") and name.endswith(_TMP_SUFFIX):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(entry.path)
                removed += 1
    return removed


def discard_written(paths, error, what, folder=None):
    """After a failed write (``error``, an OSError), remove ``paths`` (what this run had written)
    and raise one OSError that names the file, so a full disk leaves no partial result."""
    for p in paths:
        with contextlib.suppress(OSError):
            os.unlink(p)
    where = error.filename or (os.fspath(folder) if folder is not None else "the output")
    raise OSError(error.errno, f"cannot write {where}: {error.strerror or error}; nothing of "
                               f"{what} was kept") from error
