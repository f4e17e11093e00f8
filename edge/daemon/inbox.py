"""The inbox folder: noticing complete mask files, claiming them, and moving them on without loss.

A file is taken only when it is complete: inotify's IN_CLOSE_WRITE (a writer closed it) or
IN_MOVED_TO (renamed in whole), never on creation. Files found by a scan (at start, after an event
overflow, or every few seconds in ``poll`` mode, for NFS / SMB / FUSE where inotify sees nothing) are
taken once they have not changed for ``settle_s``. Dotfiles and ``*.part`` / ``*.tmp`` are a producer's
temporary names and ignored; world files, ``.prj`` and JSON sidecars travel with their image (drop
them before the image: they are looked for when the image is claimed).

A claim is an atomic rename into the work folder, so a name is worked on once however often it is
reported. Every move refuses to overwrite. What a crash leaves in work/ goes back to the inbox at
start; the attempt ledger counts how often a file was being worked on when the process died.
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import re
import select
import shutil
import stat
import struct
import time
from collections.abc import Callable
from pathlib import Path

# <sys/inotify.h>
IN_CLOSE_WRITE, IN_MOVED_TO, IN_CREATE = 0x08, 0x80, 0x100
IN_DELETE_SELF, IN_MOVE_SELF, IN_Q_OVERFLOW, IN_IGNORED = 0x400, 0x800, 0x4000, 0x8000
IN_ONLYDIR = 0x01000000
_EVENT = struct.Struct("iIII")  # wd, mask, cookie, len; then len bytes of NUL-padded name
_RENAME_NOREPLACE, _AT_FDCWD = 1, -100

IGNORED_SUFFIXES = (".part", ".tmp")
SIDECAR_SUFFIXES = (".pgw", ".pngw", ".tfw", ".tifw", ".jgw", ".jpgw", ".wld", ".prj", ".json")
# Where inotify hears only this machine's writes: another machine's files would never be seen.
REMOTE_FILESYSTEMS = {"nfs", "nfs4", "cifs", "smb3", "smbfs", "9p", "afs", "ceph", "glusterfs", "lustre"}

_libc = ctypes.CDLL(None, use_errno=True)
if hasattr(_libc, "renameat2"):
    _libc.renameat2.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
if hasattr(_libc, "inotify_add_watch"):
    _libc.inotify_add_watch.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_uint32]


class InboxGone(OSError):
    """The inbox folder itself was removed or moved away: the daemon cannot go on watching it."""


def ignored(name: str) -> bool:
    """A producer's temporary name: not (yet) a mask."""
    return name.startswith(".") or name.lower().endswith(IGNORED_SUFFIXES)


def is_sidecar(name: str) -> bool:
    return name.lower().endswith(SIDECAR_SUFFIXES)


def sidecars_of(folder: Path, name: str) -> list[str]:
    """The georeference files beside ``name`` in ``folder`` (same stem, a sidecar suffix)."""
    stem = Path(name).stem
    return sorted(
        entry for entry in os.listdir(folder)
        if is_sidecar(entry) and not ignored(entry) and entry != name
        and (Path(entry).stem == stem or entry.lower() == f"{stem}.geo.json".lower())
    )  # fmt: skip


def rename_noreplace(src: Path, dst: Path) -> None:
    """Atomic rename that raises FileExistsError rather than replace ``dst`` (renameat2 on Linux)."""
    if hasattr(_libc, "renameat2"):
        if _libc.renameat2(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), _RENAME_NOREPLACE) == 0:
            return
        err = ctypes.get_errno()
        if err not in (errno.ENOSYS, errno.EINVAL):  # EINVAL: this filesystem has no NOREPLACE
            raise OSError(err, os.strerror(err), str(src), None, str(dst))
    if os.path.lexists(dst):  # the fallback has a tiny window; only old kernels and odd filesystems take it
        raise FileExistsError(errno.EEXIST, "destination exists", str(dst))
    os.rename(src, dst)


def write_atomic(path: Path, data: bytes) -> None:
    """Write beside ``path``, fsync, rename over it, fsync the folder: readers see old or new, whole."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _odd(path: Path) -> bool:
    """Not a regular file (a symlink, folder, fifo...): never a mask, refused when claimed."""
    try:
        return not stat.S_ISREG(os.lstat(path).st_mode)
    except FileNotFoundError:
        return False


def filesystem_type(folder: Path) -> str:
    """The filesystem type of the mount that holds ``folder`` (from /proc/self/mountinfo), or ''."""
    target, best, kind = os.path.realpath(folder), "", ""
    try:
        lines = Path("/proc/self/mountinfo").read_text().splitlines()
    except OSError:
        return ""
    for line in lines:
        before, _, after = line.partition(" - ")
        point = re.sub(r"\\([0-7]{3})", lambda m: chr(int(m[1], 8)), before.split(" ")[4])  # \040: space
        inside = target == point or target.startswith(point.rstrip("/") + "/")
        if inside and len(point) > len(best):
            best, kind = point, after.split(" ")[0]
    return kind


def is_remote(folder: Path) -> bool:
    kind = filesystem_type(folder)
    return kind in REMOTE_FILESYSTEMS or kind.startswith("fuse")


class InotifyWatch:
    """An inotify watch on one folder, read without blocking (ctypes on libc, no extra package)."""

    MASK = IN_CLOSE_WRITE | IN_MOVED_TO | IN_CREATE | IN_DELETE_SELF | IN_MOVE_SELF | IN_ONLYDIR

    def __init__(self, folder: Path) -> None:
        if not hasattr(_libc, "inotify_init1"):
            raise OSError(errno.ENOSYS, "no inotify in this C library")
        self.fd = _libc.inotify_init1(os.O_NONBLOCK | os.O_CLOEXEC)
        if self.fd < 0:
            raise OSError(ctypes.get_errno(), f"inotify_init1: {os.strerror(ctypes.get_errno())}")
        if _libc.inotify_add_watch(self.fd, os.fsencode(folder), self.MASK) < 0:
            err = ctypes.get_errno()
            os.close(self.fd)
            raise OSError(err, f"inotify_add_watch {folder}: {os.strerror(err)}")

    def events(self) -> tuple[list[tuple[str, int]], bool]:
        """(name, mask) of the events waiting now, and whether the kernel's queue overflowed."""
        found, overflow = [], False
        while True:
            try:
                buf = os.read(self.fd, 65536)
            except BlockingIOError:
                return found, overflow
            offset = 0
            while offset + _EVENT.size <= len(buf):
                _wd, mask, _cookie, length = _EVENT.unpack_from(buf, offset)
                name = os.fsdecode(buf[offset + _EVENT.size : offset + _EVENT.size + length].rstrip(b"\0"))
                offset += _EVENT.size + length
                if mask & (IN_DELETE_SELF | IN_MOVE_SELF | IN_IGNORED):
                    raise InboxGone(errno.ENOENT, "the inbox folder was removed or moved")
                overflow |= bool(mask & IN_Q_OVERFLOW)
                if name:
                    found.append((name, mask))

    def close(self) -> None:
        os.close(self.fd)


class Inbox:
    """The names in the inbox that are complete and may be claimed, in the order they came.

    ``method`` "inotify", "poll" or "auto" (inotify unless the folder is on a network filesystem or
    inotify cannot be had); ``self.method`` says what was chosen and ``self.fallback`` why, if it fell
    back. Watch first, then scan: nothing written between the two is missed.
    """

    def __init__(
        self, folder: Path, method: str = "auto", poll_interval_s: float = 2.0, settle_s: float = 2.0
    ):
        self.folder, self.method = folder, method
        self.poll_interval_s, self.settle_s = poll_interval_s, settle_s
        self.fallback = ""
        self._watch: InotifyWatch | None = None
        self._ready: dict[str, None] = {}  # an ordered set
        self._settling: dict[str, None] = {}  # found by a scan, taken once unchanged for settle_s
        self._next_scan = 0.0
        if method == "auto" and is_remote(folder):
            self.method, self.fallback = "poll", f"{filesystem_type(folder)} filesystem"
        if self.method in ("auto", "inotify"):
            try:
                self._watch = InotifyWatch(folder)
                self.method = "inotify"
            except OSError as err:
                self.method, self.fallback = "poll", f"inotify unavailable ({err})"
        self.scan()

    def scan(self) -> None:
        """Every entry now in the folder: odd ones (links, folders) at once, files once settled."""
        self._next_scan = time.monotonic() + self.poll_interval_s
        found = []
        for entry in os.scandir(self.folder):
            if not (ignored(entry.name) or is_sidecar(entry.name) or entry.name in self._ready):
                try:
                    found.append((entry.stat(follow_symlinks=False).st_mtime_ns, entry.name))
                except FileNotFoundError:
                    continue
        for _mtime, name in sorted(found):  # oldest first: files are planned in the order they came
            if _odd(self.folder / name):
                self._ready[name] = None  # refused at claim: complete as it is
            else:
                self._settling[name] = None
        self._settle()

    def _settle(self) -> None:
        """Move scanned files that were not modified for ``settle_s`` into the ready set."""
        now_ns = time.time_ns()
        for name in list(self._settling):
            try:
                modified_ns = os.lstat(self.folder / name).st_mtime_ns
            except FileNotFoundError:
                del self._settling[name]
                continue
            if now_ns - modified_ns >= self.settle_s * 1e9:
                del self._settling[name]
                self._ready[name] = None

    def _note(self, name: str, mask: int) -> None:
        if ignored(name) or is_sidecar(name):
            return
        if mask & (IN_CLOSE_WRITE | IN_MOVED_TO):
            self._settling.pop(name, None)
            self._ready[name] = None
        elif mask & IN_CREATE and _odd(self.folder / name):
            self._ready[name] = None  # a symlink, folder or fifo: complete at creation, refused at claim

    def wait(self, timeout: float, wake_fd: int | None = None) -> None:
        """Block until something may be ready, ``timeout`` passes, or ``wake_fd`` becomes readable."""
        if self._ready:
            timeout = 0.0
        if self._settling:
            timeout = min(timeout, max(self.settle_s / 4, 0.05))
        if self._watch is None:
            timeout = max(0.0, min(timeout, self._next_scan - time.monotonic()))
        fds = [fd for fd in (self._watch.fd if self._watch else None, wake_fd) if fd is not None]
        readable, _, _ = select.select(fds, [], [], timeout)
        if self._watch is not None and self._watch.fd in readable:
            events, overflow = self._watch.events()
            for name, mask in events:
                self._note(name, mask)
            if overflow:  # events were lost: the folder itself is the truth
                self.scan()
        if self._watch is None and time.monotonic() >= self._next_scan:
            self.scan()
        elif self._settling:
            self._settle()

    def take(self) -> str | None:
        """The next ready name (it may have gone by the time it is claimed)."""
        if not self._ready:
            return None
        name = next(iter(self._ready))
        del self._ready[name]
        return name

    @property
    def pending(self) -> int:
        return len(self._ready) + len(self._settling)

    def close(self) -> None:
        if self._watch is not None:
            self._watch.close()
            self._watch = None


def move_with_sidecars(name: str, src: Path, dst: Path, replace: bool = False) -> list[str]:
    """Move ``src/name`` and its sidecars into ``dst``; returns the sidecar names moved.

    The mask goes first: once it is gone from ``src`` nobody else can claim it. ``replace`` lets a
    file replace one of the same name (done/ and failed/ keep the latest of a name); otherwise an
    existing name raises FileExistsError.
    """
    sidecars = sidecars_of(src, name)
    for entry in (name, *sidecars):
        if replace:
            old = dst / entry
            if old.is_dir() and not old.is_symlink():  # a refused folder of the same name, earlier
                shutil.rmtree(old)
            os.replace(src / entry, old)
        else:
            rename_noreplace(src / entry, dst / entry)
    fsync_dir(dst)
    return sidecars


class AttemptLedger:
    """How often each file in work/ was being processed when the daemon started on it: a JSON file.

    Written atomically before each attempt and cleared when the file is finished, so an entry above
    zero after a restart means the process died on that file (kill -9, OOM, a crash in native code).
    """

    def __init__(self, path: Path, warn: Callable[[str], None]) -> None:
        self.path = path
        try:
            self.attempts: dict[str, int] = json.loads(path.read_text()) if path.exists() else {}
            if not isinstance(self.attempts, dict):
                raise ValueError("not an object")
        except (OSError, ValueError) as err:
            warn(f"attempt ledger {path} unreadable ({err}): starting a new one")
            self.attempts = {}

    def begin(self, name: str) -> int:
        """Count one more attempt on ``name`` (durably, before the work starts); returns the count."""
        self.attempts[name] = self.attempts.get(name, 0) + 1
        self._write()
        return self.attempts[name]

    def previous(self, name: str) -> int:
        return int(self.attempts.get(name, 0))

    def finish(self, name: str) -> None:
        if self.attempts.pop(name, None) is not None:
            self._write()

    def keep_only(self, names: set[str]) -> None:
        """Forget entries of files no longer in work/ (finished by a run that died before clearing)."""
        stale = set(self.attempts) - names
        for name in stale:
            del self.attempts[name]
        if stale:
            self._write()

    def _write(self) -> None:
        write_atomic(self.path, json.dumps(self.attempts, indent=1, sort_keys=True).encode())
