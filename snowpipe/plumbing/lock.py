"""One writer per output folder: lease files that work across hosts on a shared file system.

``snowpipe sim`` (and ``dailies``, on its page folder) holds the folder's **exclusive** lease;
``snowpipe render`` chunks hold **shared** leases, which exclude a sim but not each other.
Readers (usdview, lighting, ``validate``, ``handoff``) never need one. The leases live in
``OUT/.snowpipe-lock/``::

    exclusive.json              the exclusive holder
    shared.<token>.json         one per shared holder

A lease is JSON naming its holder (host, pid, start time, verb, user) and when it was last
renewed. A background thread renews it every :data:`RENEW_EVERY_S`; a lease not renewed for
its ``ttl_s`` (:data:`LEASE_TTL_S`) has **expired**. A lease whose holder ran on this host and
is gone (the pid has exited, was reused, or the host rebooted) is **dead** at once. Expired
and dead leases are taken over with a warning; a live one makes the newcomer wait
(``wait_s``) or fail with :class:`LockHeld` (exit 2), one line naming the holder.

Why these steps are safe without ``flock`` (which NFS does not promise across clients):

* The exclusive lease is created by ``link()``-ing a complete temporary file to its name,
  which is atomic and fails if the name exists, on local disks and on NFS alike.
* A stale lease is renamed aside (only one taker's rename succeeds) and the file moved is
  compared with the one judged stale; if a fresh lease was moved instead, it is put back.
* A shared holder writes its own lease first, then looks for an exclusive one; an exclusive
  holder creates its lease first, then looks for shared ones. Whichever looks second sees
  the other. The shared newcomer withdraws at once; the exclusive one waits
  :data:`WITHDRAW_GRACE_S` for shared leases that withdraw, so a tie goes to the exclusive.
* Each renewal checks that the lease is still its holder's. If it was taken over (the holder
  stalled past its TTL), :meth:`Lease.check` raises :class:`LockLost` and ``sim`` stops before
  its next publish.

Expiry compares the holder's clock with the reader's: farm hosts need synchronized clocks
(NTP), as for any lease. The TTL is long against clock skew and short against a lost host.

The folder also carries a **publishing mark**, ``OUT/.snowpipe-publishing.json``, from a sim's
first frame publish until its assembly is written. A mark without a live sim means a sim
stopped half way: the frame layers and ``snow.usda`` do not match, so ``render`` and
``handoff`` refuse the folder until the sim is rerun (it resumes).
"""
from __future__ import annotations

import errno
import getpass
import json
import logging
import os
import pwd
import random
import secrets
import socket
import threading
import time
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, replace
from datetime import datetime
from pathlib import Path
from typing import Any, Iterable, Iterator

from snowpipe.exceptions import OutputError
from snowpipe.plumbing.fsutil import NEW_FILE_MODE, atomic_write_text, create_temporary

log = logging.getLogger(__name__)

EXCLUSIVE = "exclusive"
SHARED = "shared"
LOCK_DIR = ".snowpipe-lock"
PUBLISHING_MARK = ".snowpipe-publishing.json"
#: Seconds a lease stays valid without renewal. A sim frame never blocks renewal (the native
#: core releases the GIL); a lost host's lease frees its folder this long after it died.
LEASE_TTL_S = 60.0
RENEW_EVERY_S = 10.0
#: How long a new exclusive holder waits for shared newcomers that saw it to withdraw.
WITHDRAW_GRACE_S = 2.0
POLL_S = 1.0
_EXCLUSIVE_NAME = "exclusive.json"
_SHARED_GLOB = "shared.*.json"


class LockHeld(OutputError):
    """Another live process holds a lease that excludes this one (exit 2)."""


class LockLost(OutputError):
    """This process's lease was taken over while it ran (it stalled past its TTL)."""


@dataclass(frozen=True)
class Holder:
    """What a lease file says about the process holding it."""

    mode: str
    host: str
    pid: int
    verb: str
    user: str
    started: float  # epoch seconds, holder's clock
    renewed: float
    ttl_s: float
    token: str
    pid_start: int | None = None  # /proc/<pid>/stat start time, ticks since boot
    pid_namespace: str | None = None
    boot_id: str | None = None

    def describe(self) -> str:
        """``snowpipe sim on host h, pid 12, user u, started 2025-01-01T10:00:00+00:00``."""
        started = datetime.fromtimestamp(self.started).astimezone().isoformat(timespec="seconds")
        return f"snowpipe {self.verb} on host {self.host}, pid {self.pid}, user {self.user}, started {started}"

    def expired(self, now: float | None = None) -> bool:
        return (time.time() if now is None else now) - self.renewed > self.ttl_s

    def dead_here(self) -> str | None:
        """Why the holder is certainly gone, judged on its own host; None when it may live."""
        if self.host != socket.gethostname():
            return None
        if self.pid_namespace and self.pid_namespace != _pid_namespace():
            return None  # another container with this host name: only expiry can tell
        if self.boot_id and _boot_id() and self.boot_id != _boot_id():
            return "the host rebooted since"
        running, start = _process(self.pid)
        if not running:
            return f"process {self.pid} has exited"
        if start is not None and self.pid_start is not None and start != self.pid_start:
            return f"process {self.pid} has exited (its pid now belongs to another process)"
        return None

    def stale_reason(self) -> str | None:
        """Why the lease may be taken over (expired or dead), or None while it is live."""
        dead = self.dead_here()
        if dead is not None:
            return dead
        if self.expired():
            age = time.time() - self.renewed
            return f"its lease expired (last renewed {age:.0f} s ago, TTL {self.ttl_s:.0f} s)"
        return None


@dataclass
class _Found:
    holder: Holder
    raw: bytes  # the bytes judged, to recognise the same lease when renaming it aside


class _Busy(Exception):
    def __init__(self, holder: Holder) -> None:
        self.holder = holder


class Lease:
    """A lease this process holds; renewed by a daemon thread until :meth:`release`."""

    def __init__(self, folder: Path, path: Path, holder: Holder) -> None:
        self.folder = folder
        self.path = path
        self.holder = holder
        self.lost: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._renew_loop, name=f"lease {path}", daemon=True)

    @property
    def mode(self) -> str:
        return self.holder.mode

    def check(self) -> None:
        """@throw LockLost when another process took this lease over."""
        if self.lost is not None:
            raise LockLost(f"{self.folder}: lost the {self.mode} lock: {self.lost}; stopping before "
                           f"writing more (this process stalled for over {self.holder.ttl_s:.0f} s)")

    def renew(self) -> None:
        """Rewrite the lease with a new renewal time, if it is still this process's."""
        current = _read(self.path)
        if current is None or current.holder.token != self.holder.token:
            by = f"taken over by {current.holder.describe()}" if current else "its lease file was removed"
            if self.lost is None:
                log.error("%s: %s", self.folder, by)
            self.lost = by
            return
        self.holder = replace(self.holder, renewed=time.time())
        _write_replace(self.path, self.holder)

    def start_renewing(self) -> None:
        self._thread.start()

    def release(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()
        current = _read(self.path)
        if current is not None and current.holder.token == self.holder.token:
            self.path.unlink(missing_ok=True)
        # A shared lease whose holder died (a preempted render chunk) would keep the folder
        # looking busy to a sim on another host until it expired: the last holder sweeps it.
        for shared in sorted(self.path.parent.glob(_SHARED_GLOB)):
            found = _read(shared)
            reason = found.holder.stale_reason() if found is not None else None
            if reason is not None:
                _take_over(shared, found, reason)
        try:
            self.path.parent.rmdir()  # the last holder leaves no lock folder behind
        except OSError:
            pass  # others hold leases in it (or are just creating theirs)

    def _renew_loop(self) -> None:
        while not self._stop.wait(RENEW_EVERY_S):
            try:
                self.renew()
            except OSError as exc:  # a file server hiccup: the next renewal may work
                log.warning("%s: could not renew the lock: %s", self.folder, exc.strerror or exc)


# Leases held by this process, by folder and thread: a verb that calls another (``run`` holds
# the exclusive lease while its sim, render and dailies take theirs) must not lock itself out.
_held: dict[tuple[Path, int], Lease] = {}
_held_guard = threading.Lock()


@contextmanager
def output_lock(folder: Path | str, mode: str, verb: str, wait_s: float = 0.0) -> Iterator[Lease]:
    """Hold ``folder``'s ``mode`` lease (:data:`EXCLUSIVE` or :data:`SHARED`) inside the block.

    Waits up to ``wait_s`` seconds for a live conflicting holder to finish, polling. Inside a
    block that already holds the folder's exclusive lease (or its shared one, for ``SHARED``)
    this yields that lease.

    @throw LockHeld naming the holder, when one still holds the folder after ``wait_s``.
    @throw OutputError when the lock folder cannot be written.
    """
    if mode not in (EXCLUSIVE, SHARED):
        raise ValueError(f"lock mode {mode!r} is not {EXCLUSIVE!r} or {SHARED!r}")
    folder = Path(folder)
    key = (folder.resolve(), threading.get_ident())
    with _held_guard:
        outer = _held.get(key)
    if outer is not None:
        if outer.mode == SHARED and mode == EXCLUSIVE:
            raise RuntimeError(f"{folder}: cannot take the exclusive lock inside a shared one")
        yield outer
        return
    lease = _acquire(folder, mode, verb, wait_s)
    with _held_guard:
        _held[key] = lease
    try:
        yield lease
    finally:
        with _held_guard:
            _held.pop(key, None)
        lease.release()


@contextmanager
def output_locks(requests: Iterable[tuple[Path, str]], verb: str, wait_s: float = 0.0) -> Iterator[None]:
    """Hold several folders' leases (``(folder, mode)`` pairs) at once.

    A folder named twice gets the stronger mode; folders are locked in sorted order, so two
    processes waiting on the same set cannot deadlock.
    """
    modes: dict[Path, tuple[Path, str]] = {}
    for folder, mode in requests:
        key = Path(folder).resolve()
        if key not in modes or mode == EXCLUSIVE:
            modes[key] = (Path(folder), mode)
    with ExitStack() as stack:
        for key in sorted(modes):
            folder, mode = modes[key]
            stack.enter_context(output_lock(folder, mode, verb, wait_s))
        yield


def lock_dir(folder: Path) -> Path:
    return Path(folder) / LOCK_DIR


def holders(folder: Path | str) -> list[Holder]:
    """Every lease in ``folder``, live or not (for messages and tests)."""
    found = []
    directory = lock_dir(Path(folder))
    for path in [directory / _EXCLUSIVE_NAME, *sorted(directory.glob(_SHARED_GLOB))]:
        lease = _read(path)
        if lease is not None:
            found.append(lease.holder)
    return found


def write_lease(path: Path, holder: Holder) -> None:
    """Write a lease file as a holder would (tests forge foreign leases with it)."""
    _write_replace(path, holder)


def new_holder(mode: str, verb: str) -> Holder:
    """A :class:`Holder` for this process."""
    now = time.time()
    return Holder(mode=mode, host=socket.gethostname(), pid=os.getpid(), verb=verb, user=_user(),
                  started=now, renewed=now, ttl_s=LEASE_TTL_S, token=secrets.token_hex(8),
                  pid_start=_process(os.getpid())[1], pid_namespace=_pid_namespace(), boot_id=_boot_id())


# --------------------------------------------------------------------------------------------
# Publishing mark


def mark_publishing(out_dir: Path, lease: Lease) -> None:
    """Mark ``out_dir`` as being republished: before a sim rewrites its first frame."""
    if not (Path(out_dir) / PUBLISHING_MARK).is_file():
        atomic_write_text(Path(out_dir) / PUBLISHING_MARK, _encode(lease.holder).decode())


def clear_publishing(out_dir: Path) -> None:
    """Remove the mark: the frame layers and the assembly match again."""
    (Path(out_dir) / PUBLISHING_MARK).unlink(missing_ok=True)


def publishing_holder(out_dir: Path | str) -> Holder | None:
    """Who marked ``out_dir`` as being republished, when it is; None for a consistent folder."""
    path = Path(out_dir) / PUBLISHING_MARK
    found = _read(path)
    return found.holder if found is not None else None


def check_published(out_dir: Path | str) -> None:
    """@throw OutputError when ``out_dir`` is half republished (a sim runs or stopped midway)."""
    holder = publishing_holder(out_dir)
    if holder is None:
        return
    lease = _read(lock_dir(Path(out_dir)) / _EXCLUSIVE_NAME)
    running = lease is not None and lease.holder.token == holder.token and lease.holder.stale_reason() is None
    if running:
        raise OutputError(f"{out_dir}: half published: {holder.describe()} is publishing it now; its frame "
                          f"layers and snow.usda match again once that sim finishes")
    raise OutputError(f"{out_dir}: half published: {holder.describe()} stopped before assembling it; its frame "
                      f"layers and snow.usda do not match until that sim is rerun (it resumes) and finishes")


# --------------------------------------------------------------------------------------------
# @cond internals


def _acquire(folder: Path, mode: str, verb: str, wait_s: float) -> Lease:
    directory = lock_dir(folder)
    if not folder.is_dir():
        raise OutputError(f"{folder}: no such folder")
    deadline = time.monotonic() + max(0.0, wait_s)
    announced = False
    while True:
        holder = new_holder(mode, verb)
        try:
            directory.mkdir(exist_ok=True)
            _remove_old_scratch(directory)
            path = _try_exclusive(directory, holder) if mode == EXCLUSIVE else _try_shared(directory, holder)
        except _Busy as busy:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                hint = "; wait for it to finish, or pass --wait SECONDS" if wait_s <= 0 else \
                    f"; waited {wait_s:g} s"
                raise LockHeld(f"{folder}: in use by {busy.holder.describe()}{hint}") from None
            if not announced:
                log.info("%s: waiting up to %g s for %s", folder, wait_s, busy.holder.describe())
                announced = True
            time.sleep(min(remaining, POLL_S * random.uniform(0.5, 1.0)))
            continue
        except FileNotFoundError:
            continue  # the last holder removed the empty lock folder meanwhile
        except OSError as exc:
            raise OutputError(f"{directory}: cannot write the lock ({exc.strerror or exc})") from None
        lease = Lease(folder, path, holder)
        lease.start_renewing()
        log.debug("%s: holding the %s lock (%s)", folder, mode, path.name)
        return lease


def _try_exclusive(directory: Path, holder: Holder) -> Path:
    path = directory / _EXCLUSIVE_NAME
    for _ in range(3):  # a takeover can race another taker; then judge again
        if _create(path, holder):
            break
        found = _read(path)
        if found is None:
            continue  # released between our attempt and our look
        reason = found.holder.stale_reason()
        if reason is None:
            raise _Busy(found.holder)
        _take_over(path, found, reason)
    else:
        raise _Busy(found.holder if found else holder)
    deadline = time.monotonic() + WITHDRAW_GRACE_S
    while True:
        live = []
        for shared in sorted(directory.glob(_SHARED_GLOB)):
            found = _read(shared)
            if found is None:
                continue
            reason = found.holder.stale_reason()
            if reason is None:
                live.append(found.holder)
            else:
                _take_over(shared, found, reason)
        if not live:
            return path
        if time.monotonic() >= deadline:
            path.unlink(missing_ok=True)
            raise _Busy(live[0])
        time.sleep(0.05)


def _try_shared(directory: Path, holder: Holder) -> Path:
    path = directory / f"shared.{holder.token}.json"
    _write_replace(path, holder)
    exclusive = directory / _EXCLUSIVE_NAME
    for _ in range(3):
        found = _read(exclusive)
        if found is None:
            return path
        reason = found.holder.stale_reason()
        if reason is None:
            path.unlink(missing_ok=True)
            raise _Busy(found.holder)
        _take_over(exclusive, found, reason)
    path.unlink(missing_ok=True)
    raise _Busy(found.holder)


def _take_over(path: Path, stale: _Found, reason: str) -> None:
    """Remove the stale lease at ``path`` unless a fresh one replaced it meanwhile."""
    aside = path.with_name(f".stale.{secrets.token_hex(4)}.json")
    try:
        os.rename(path, aside)
    except FileNotFoundError:
        return  # another newcomer took it first
    try:
        if aside.read_bytes() != stale.raw:
            # Renewed or replaced since we judged it: that lease is live, put it back.
            try:
                os.link(aside, path)
            except FileExistsError:
                log.debug("%s: could not restore a fresh lease (its holder will notice)", path)
            return
    finally:
        aside.unlink(missing_ok=True)
    log.warning("%s: taking over the %s lock of %s: %s", path.parent.parent, stale.holder.mode,
                stale.holder.describe(), reason)


def _encode(holder: Holder) -> bytes:
    return (json.dumps(asdict(holder), indent=1, sort_keys=True) + "\n").encode()


def _write_synced(fd: int, holder: Holder) -> None:
    """Write the lease to ``fd`` (and close it), on disk before a rename or link names it."""
    with os.fdopen(fd, "wb") as fh:
        fh.write(_encode(holder))
        fh.flush()
        os.fsync(fh.fileno())


def _write_temporary(path: Path, holder: Holder) -> Path:
    tmp, _mode = create_temporary(path, ".json")
    _write_synced(os.open(tmp, os.O_WRONLY), holder)
    return tmp


def _create(path: Path, holder: Holder) -> bool:
    """Create ``path`` holding ``holder``'s lease, complete, only if it does not exist."""
    tmp = _write_temporary(path, holder)
    try:
        os.link(tmp, path)
        return True
    except FileExistsError:
        return False
    except OSError as exc:
        if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EMLINK):
            raise
        return _create_without_links(path, holder)
    finally:
        tmp.unlink(missing_ok=True)


def _create_without_links(path: Path, holder: Holder) -> bool:
    """O_EXCL creation for file systems without hard links; a reader that catches the file
    before its bytes judges it by its mtime (see ``_read``), so it counts as live."""
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, NEW_FILE_MODE)
    except FileExistsError:
        return False
    _write_synced(fd, holder)
    return True


def _write_replace(path: Path, holder: Holder) -> None:
    tmp = _write_temporary(path, holder)
    try:
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _read(path: Path) -> _Found | None:
    """The lease at ``path``; None when there is none. A lease that cannot be read (being
    written on a file system without links, damaged, or another user's under a private umask)
    counts from its mtime with the default TTL, and names the file's owner."""
    try:
        info = path.stat()
        raw = path.read_bytes()
    except FileNotFoundError:
        return None
    except PermissionError:
        raw = b""
    try:
        fields: dict[str, Any] = json.loads(raw)
        holder = Holder(**fields)
        if not isinstance(holder.pid, int) or not isinstance(holder.renewed, (int, float)):
            raise TypeError("bad field types")
    except (ValueError, TypeError):
        holder = Holder(mode="unknown", host="unknown", pid=0, verb=f"(unreadable lease {path.name})",
                        user=_owner(info.st_uid), started=info.st_mtime, renewed=info.st_mtime,
                        ttl_s=LEASE_TTL_S, token="")
    return _Found(holder, raw)


def _remove_old_scratch(directory: Path) -> None:
    """Temporaries and set-aside leases of killed newcomers, once older than a TTL."""
    cutoff = time.time() - LEASE_TTL_S
    for path in directory.glob(".*"):
        try:
            if path.is_file() and path.stat().st_mtime < cutoff:
                path.unlink(missing_ok=True)
        except OSError:
            continue


def _user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return str(os.getuid())


def _owner(uid: int) -> str:
    try:
        return pwd.getpwuid(uid).pw_name
    except KeyError:
        return str(uid)


def _process(pid: int) -> tuple[bool, int | None]:
    """(running, start time in clock ticks since boot or None when unknown) of a process.

    A zombie (killed, not yet reaped) is not running. Where /proc hides other users'
    processes (``hidepid``), ``kill(pid, 0)`` still tells whether the pid exists.
    """
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False, None
        except PermissionError:
            pass
        return True, None
    fields = text[text.rindex(")") + 2:].split()  # after "pid (comm) "
    if fields[0] in ("Z", "X"):
        return False, None
    return True, int(fields[19])


def _pid_namespace() -> str | None:
    try:
        return os.readlink("/proc/self/ns/pid")
    except OSError:
        return None


def _boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None
