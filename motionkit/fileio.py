"""Atomic file output: write to a temporary file beside the target, then rename.

A crash or an error midway never leaves a partial file under the final name,
and an existing file is never replaced unless ``force`` is given.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import os
import re
import socket
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from motionkit.errors import DiskFullError, MotionkitError, OutputExistsError

if TYPE_CHECKING:
    import h5py

_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def is_disk_full(exc: BaseException) -> bool:
    """True for the "no space left" failures of plain writes (OSError ENOSPC/EDQUOT) and of the C++
    writers that report them as text (HDF5's ``errno = 28``, torch's zip writer)."""
    if isinstance(exc, OSError) and exc.errno in _DISK_FULL:
        return True
    text = str(exc)
    return "No space left on device" in text or "Disk quota exceeded" in text or "errno = 28" in text


def disk_full_error(path: str | Path) -> DiskFullError:
    """The one-line error for a full filesystem under ``path``."""
    return DiskFullError("no space left on device (nothing was written under this name; free space and "
                         "rerun)", path)


TMP_SUFFIX = ".tmp"
_STALE_UNTAGGED_S = 24 * 3600.0  # temp files of older versions (no writer tag): removed after a day


def _writer_tag() -> str:
    """``<host>-<pid>`` of this process, in every temporary file's name, so that a later writer can
    tell a dead writer's leftovers (same host, no such process) from a live one's."""
    host = re.sub(r"[^A-Za-z0-9]+", "", socket.gethostname())[:32] or "host"
    return f"{host}-{os.getpid()}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


def clean_stale_temps(directory: str | Path) -> list[Path]:
    """Remove the temporary files of writers that died in ``directory`` (kill -9, power loss); returns them.

    A temporary file is ``.<name>.<host>-<pid>.<random>.tmp``; it is stale when
    ``host`` is this machine and no process ``pid`` runs. Another host's files
    (a shared filesystem) are left alone; untagged ones (older motionkit
    versions) only after a day. A live writer's file is never touched.
    """
    directory = Path(directory)
    here = _writer_tag().rsplit("-", 1)[0]
    removed = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    now = time.time()
    for e in entries:
        if not (e.name.startswith(".") and e.name.endswith(TMP_SUFFIX)) or not e.is_file(follow_symlinks=False):
            continue
        m = _TAGGED.match(e.name)
        if m is not None:
            stale = m["host"] == here and not _pid_alive(int(m["pid"]))
        else:
            try:
                stale = now - e.stat(follow_symlinks=False).st_mtime > _STALE_UNTAGGED_S
            except OSError:
                continue
        if stale:
            with contextlib.suppress(OSError):
                os.unlink(e.path)
                removed.append(Path(e.path))
    return removed


_TAGGED = re.compile(r"^\..+\.(?P<host>[A-Za-z0-9]+)-(?P<pid>\d+)\.[^.]+\.tmp$")


@contextlib.contextmanager
def atomic_output(path: str | Path, force: bool = False) -> Iterator[Path]:
    """Yield a temporary path to write; on success it is renamed to ``path``.

    Raises :class:`OutputExistsError` if ``path`` exists and ``force`` is false, also when
    another process creates it while this one writes (the final rename never replaces it);
    :class:`DiskFullError` when the filesystem is full.
    On any exception the temporary file is removed and ``path`` is untouched.
    """
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError("output exists; use --force to overwrite", path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean_stale_temps(path.parent)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{_writer_tag()}.", suffix=TMP_SUFFIX, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb") as f:  # on disk before the rename: a crash leaves old or new, never half
            os.fsync(f.fileno())
        # mkstemp creates 0600; give the file the permissions a plain open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp_path, 0o666 & ~umask)
        if force:
            os.replace(tmp_path, path)
        else:
            _rename_no_clobber(tmp_path, path)
    except BaseException as e:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        if is_disk_full(e):
            raise disk_full_error(path) from None
        raise


def _rename_no_clobber(tmp: Path, path: Path) -> None:
    """Move ``tmp`` to ``path`` unless ``path`` exists by now (another process may have written it
    since the check): a hard link fails atomically on an existing name. Filesystems without hard
    links fall back to a checked rename."""
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise OutputExistsError("output exists; use --force to overwrite", path) from None
    except OSError as e:
        if e.errno not in (errno.EPERM, errno.EXDEV, errno.ENOTSUP, errno.EMLINK) or path.exists():
            raise
        os.replace(tmp, path)
        return
    tmp.unlink()


def write_bytes_atomic(path: str | Path, data: bytes | memoryview, force: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (plain writes: a full disk is a clean DiskFullError)."""
    path = Path(path)
    with atomic_output(path, force=force) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return path


@contextlib.contextmanager
def h5_output(path: str | Path, force: bool = False) -> Iterator[h5py.File]:
    """An HDF5 file for writing, built in memory and written to ``path`` atomically on success.

    HDF5 writes lazily and, on a full disk, fails while closing (or crashes in
    h5py's finalisers); building the file image in memory leaves only one plain
    write to the disk, whose failure is a clean :class:`DiskFullError`. The file
    format is HDF5 1.10's (checksummed metadata); datasets add Fletcher-32.
    """
    import h5py

    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError("output exists; use --force to overwrite", path)
    buf = io.BytesIO()
    # libver "v110": superblock v3 and version-2 object headers, whose metadata carry checksums too, so
    # flipped bits in headers, attributes and indexes are an error on read instead of garbage or a hang
    with h5py.File(buf, "w", libver=("v110", "latest"), userblock_size=USERBLOCK) as f:
        yield f
    image = bytearray(buf.getbuffer())
    image[:USERBLOCK] = _userblock(hashlib.sha256(memoryview(image)[USERBLOCK:]).hexdigest())
    write_bytes_atomic(path, image, force=force)


# Every HDF5 file motionkit writes starts with a 512-byte user block (HDF5 skips it) holding the sha256
# of the rest of the file; reading verifies it before HDF5 parses a byte, so damage anywhere (data,
# metadata, attributes) is one error line, never garbage, a crash or a hang in the HDF5 library.
USERBLOCK = 512
_MAGIC = b"motionkit-sha256 "


def _userblock(hexdigest: str) -> bytes:
    text = _MAGIC + hexdigest.encode() + b"\n"
    return text + b"\0" * (USERBLOCK - len(text))


def verify_h5_checksum(path: Path, kind: str) -> None:
    """Raise one SchemaError line if ``path`` carries a motionkit checksum that its bytes do not match.
    Files without one (written before checksums, or by other tools) pass to HDF5's own checks."""
    from motionkit.errors import SchemaError

    with open(path, "rb") as f:
        head = f.read(USERBLOCK)
        if not head.startswith(_MAGIC[:9]):  # b"motionkit": a (possibly damaged) motionkit user block
            return
        h = hashlib.sha256()
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    want = head[len(_MAGIC):len(_MAGIC) + 64].decode(errors="replace")
    if not head.startswith(_MAGIC) or want != h.hexdigest():
        raise SchemaError(f"corrupt {kind} file: checksum mismatch (the file's sha256 differs from the one "
                          "recorded when it was written: damaged or edited)", path)


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def open_checked_h5(path: str | Path, schema: str, version: int, attrs, datasets, kind: str, hint: dict | None = None):
    """Open an HDF5 file of a motionkit schema for reading, or raise one SchemaError line.

    Checks that the file exists and is HDF5, that its ``schema`` attribute is
    ``schema`` (``hint`` maps other schema names to an extra remark), that its
    ``schema_version`` is ``version``, and that every name in ``attrs`` and
    ``datasets`` is present. Returns the open ``h5py.File`` (use it in ``with``).
    """
    import h5py

    from motionkit.errors import SchemaError

    path = Path(path)
    if not path.is_file():
        raise SchemaError(f"{kind} file not found", path)
    verify_h5_checksum(path, kind)
    try:
        f = h5py.File(path, "r")
    except Exception as e:  # noqa: BLE001 - OSError mostly; damaged superblocks raise others too
        raise SchemaError(f"not a readable HDF5 file ({e.__class__.__name__}: {(str(e).splitlines() or [''])[0]})",
                          path) from None
    try:
        with corrupt_file_errors(path, kind):
            _check_h5_header(f, path, schema, version, attrs, datasets, kind, hint)
    except BaseException:
        f.close()
        raise
    return f


def _check_h5_header(f, path: Path, schema: str, version: int, attrs, datasets, kind: str, hint: dict | None) -> None:
    """The schema, version and required names of an open file (see :func:`open_checked_h5`)."""
    from motionkit.errors import SchemaError

    found = f.attrs.get("schema")
    if isinstance(found, bytes):
        found = found.decode(errors="replace")
    if found != schema:
        extra = (hint or {}).get(found, "")
        raise SchemaError(f"not a motionkit {kind} (schema attribute is {found!r}){extra}", path)
    got = int(f.attrs.get("schema_version", -1))
    if got != version:
        raise SchemaError(f"{kind} schema version {got} is not supported (expected {version})", path)
    missing = [a for a in attrs if a not in f.attrs]
    if missing:
        raise SchemaError(f"missing attributes {missing}", path)
    missing = [d for d in datasets if d not in f]
    if missing:
        raise SchemaError(f"missing datasets {missing}", path)


@contextlib.contextmanager
def corrupt_file_errors(path: str | Path, kind: str) -> Iterator[None]:
    """Turn any failure while decoding a motionkit HDF5 file into one :class:`SchemaError` line.

    Bit flips can hit HDF5 metadata, attributes or data (a Fletcher-32
    checksum mismatch is an ``OSError``); h5py and json then raise assorted
    exceptions (OSError, KeyError, ValueError, TypeError, UnicodeDecodeError,
    RuntimeError...). A user-facing error passes through unchanged.
    """
    from motionkit.errors import SchemaError

    try:
        yield
    except MotionkitError:
        raise
    except Exception as e:  # noqa: BLE001 - whatever a damaged file makes h5py or json raise
        first = str(e).splitlines()[0][:160] if str(e) else ""
        low = first.lower()
        # Fletcher-32 is the only filter motionkit writes: a failing filter on read is a checksum mismatch
        why = "checksum mismatch" if any(w in low for w in ("fletcher", "checksum", "filter returned failure")) \
            else "unreadable"
        raise SchemaError(f"corrupt {kind} file: {why} ({e.__class__.__name__}: {first})", path) from None


def reseal_h5(path: str | Path) -> None:
    """Record the current sha256 in a motionkit HDF5 file's user block after a deliberate edit (h5py "a"
    mode), e.g. to build a schema-invalid test file; without it reading refuses the edited file."""
    path = Path(path)
    with open(path, "r+b") as f:
        head = f.read(USERBLOCK)
        if not head.startswith(_MAGIC):
            raise ValueError(f"{path}: no motionkit checksum block")
        h = hashlib.sha256()
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
        f.seek(0)
        f.write(_userblock(h.hexdigest()))
