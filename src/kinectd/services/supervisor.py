"""The supervisor of ``kinectd run``: one child process per sensor (and the fusion worker).

Why child processes: a sensor's driver runs native code (libfreenect, OpenNI2) that can take
the whole process down; fakenect, for one, calls ``abort()`` or ``exit(1)`` on bad input. Run
in-process, one bad sensor would end the whole rig. Each capture therefore runs as a child
process, and the supervisor only starts, watches, restarts and stops them; it loads no driver
itself, so nothing a child does can crash it.

Restart policy: a child that exits with code 0 has finished (a replay played once) and is not
restarted; when every child has finished, :meth:`Supervisor.run` returns. A child that exits
with another code or dies by a signal is logged at ERROR and started again after a backoff
that doubles on each failure up to ``backoff_max_s``, so that a sensor unplugged for minutes
costs a start every ``backoff_max_s`` rather than a busy crash loop. A child that ran at least
``stable_after_s`` before failing counts as healthy again: its backoff restarts from
``backoff_initial_s``.

A child that exits with :data:`EXIT_CANNOT_BIND` could not bind its endpoint (another
program holds the port, the address is not this host's): restarting it cannot help unless
that program goes away, so after ``bind_attempts`` such exits in a row (with the usual
backoff between them: an old instance may still be releasing the port) the supervisor gives
up on it: the child is ``failed``, logged at ERROR, and never started again; its siblings
run on. :meth:`Supervisor.run` returns once every child has finished or failed.

Stop sequence: once ``should_stop()`` is true, every running child gets SIGTERM; the children
have ``stop_timeout_s`` in total to exit, then the rest get SIGKILL, and every child is reaped
(no zombies). Children share the supervisor's process group (``start_new_session=False``) so
that a Ctrl-C in the terminal reaches them too, and they call :func:`die_with_parent` so that
they do not outlive a supervisor killed by SIGKILL (no orphans).

The supervisor installs no signal handlers and starts no threads: the CLI's top layer owns the
signals and hands in ``should_stop``; time goes through the injected :class:`Clock`, so that
the restart policy is tested with a :class:`~kinectd.clock.ManualClock` and a fake spawn.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import logging
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

from kinectd.clock import Clock

log = logging.getLogger(__name__)

# <linux/prctl.h>: deliver a signal to this process when its parent thread exits.
_PR_SET_PDEATHSIG = 1

# The exit status of a kinectd process that could not bind its endpoint (the CLI returns it;
# 2 is a configuration error, 1 any other).
EXIT_CANNOT_BIND = 3


class Process(Protocol):
    """What the supervisor uses of a child process (a subset of :class:`subprocess.Popen`)."""

    @property
    def pid(self) -> int: ...

    def poll(self) -> int | None: ...

    def send_signal(self, sig: int) -> None: ...

    def kill(self) -> None: ...

    def wait(self, timeout: float | None = None) -> int: ...


@dataclass(frozen=True)
class ChildSpec:
    name: str  # e.g. "capture.k0"
    argv: tuple[str, ...]  # the full command line, argv[0] included
    env: Mapping[str, str] | None = None  # the child's full environment (None: inherit ours)


@dataclass(frozen=True)
class SupervisorParams:
    backoff_initial_s: float = 0.5
    backoff_max_s: float = 30.0
    # A child that ran at least this long before failing gets its backoff reset.
    stable_after_s: float = 10.0
    # SIGTERM, then SIGKILL for the children still running this long after.
    stop_timeout_s: float = 5.0
    poll_interval_s: float = 0.1
    # Give up on a child after this many EXIT_CANNOT_BIND exits in a row.
    bind_attempts: int = 5

    def __post_init__(self) -> None:
        # Zero delays would turn the watch loop into a busy loop.
        if self.backoff_initial_s <= 0.0 or self.poll_interval_s <= 0.0:
            raise ValueError("backoff_initial_s and poll_interval_s must be positive")
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s must be at least backoff_initial_s")
        if self.stop_timeout_s < 0.0 or self.stable_after_s < 0.0:
            raise ValueError("stop_timeout_s and stable_after_s must not be negative")
        if self.bind_attempts < 1:
            raise ValueError("bind_attempts must be at least 1")


class ChildState(Enum):
    RUNNING = "running"
    BACKOFF = "backoff"  # failed (or not started yet), waiting to be started
    STOPPED = "stopped"  # finished with code 0, or stopped by the supervisor
    FAILED = "failed"  # given up on: could not bind its endpoint bind_attempts times


@dataclass
class ChildStatus:
    name: str
    state: ChildState
    pid: int | None  # of the running process, else None
    starts: int  # successful spawns so far
    last_exit: str  # "" before the first exit, else e.g. "exit code 1", "killed by SIGABRT"
    next_start_ns: int | None  # monotonic time of the next start while in BACKOFF


_ENDED = frozenset({ChildState.STOPPED, ChildState.FAILED})


def popen_spawn(spec: ChildSpec) -> Process:
    """Start ``spec`` as a real child process in our session and process group.

    stdin is /dev/null (a child must never steal the terminal's input); stdout and stderr are
    inherited so that the children's logs land where the supervisor's do (journald, terminal).
    """
    return subprocess.Popen(
        spec.argv,
        env=None if spec.env is None else dict(spec.env),
        stdin=subprocess.DEVNULL,
        start_new_session=False,
    )


def describe_exit(returncode: int) -> str:
    """``Popen.returncode`` in words: "exit code 1", "killed by SIGABRT"."""
    if returncode >= 0:
        return f"exit code {returncode}"
    try:
        return f"killed by {signal.Signals(-returncode).name}"
    except ValueError:  # a real-time signal has no name
        return f"killed by signal {-returncode}"


@dataclass
class _Child:
    spec: ChildSpec
    status: ChildStatus
    backoff_s: float  # the delay before the next restart after a failure
    process: Process | None = None
    started_ns: int = 0
    bind_failures: int = 0  # EXIT_CANNOT_BIND exits in a row


class Supervisor:
    """Runs a fixed set of child processes, restarting the ones that fail, until stopped."""

    def __init__(
        self,
        specs: Sequence[ChildSpec],
        clock: Clock,
        params: SupervisorParams = SupervisorParams(),
        spawn: Callable[[ChildSpec], Process] = popen_spawn,
    ) -> None:
        names = [spec.name for spec in specs]
        if len(set(names)) != len(names):
            raise ValueError(f"child names must be unique: {names}")
        self._clock = clock
        self._params = params
        self._spawn = spawn
        self._children = [
            _Child(
                spec=spec,
                status=ChildStatus(spec.name, ChildState.STOPPED, None, 0, "", None),
                backoff_s=params.backoff_initial_s,
            )
            for spec in specs
        ]

    def status(self) -> list[ChildStatus]:
        """A snapshot of every child, in the order of the specs (copies: safe to keep)."""
        return [dataclasses.replace(child.status) for child in self._children]

    def failed(self) -> list[str]:
        """The children given up on (state ``failed``)."""
        return [c.spec.name for c in self._children if c.status.state is ChildState.FAILED]

    def run(self, should_stop: Callable[[], bool]) -> None:
        """Start every child and keep them running until ``should_stop()`` or all finished.

        Whatever ends the loop (``should_stop``, every child done, an exception such as
        KeyboardInterrupt), the children are stopped and reaped before this returns.
        """
        now_ns = self._clock.monotonic_ns()
        for child in self._children:
            self._schedule(child, now_ns)  # due at once: started by the first iteration
        try:
            while not should_stop():
                self._start_due()
                self._reap_exited()
                if all(c.status.state in _ENDED for c in self._children):
                    failed = self.failed()
                    if failed:
                        log.error("every child has finished or failed (failed: %s)", failed)
                    else:
                        log.info("every child has finished")
                    return
                self._clock.sleep(self._idle_s())
        finally:
            self._stop_all()

    def _schedule(self, child: _Child, at_ns: int) -> None:
        child.process = None
        child.status.state = ChildState.BACKOFF
        child.status.pid = None
        child.status.next_start_ns = at_ns

    def _start_due(self) -> None:
        now_ns = self._clock.monotonic_ns()
        for child in self._children:
            due_ns = child.status.next_start_ns
            if child.status.state is ChildState.BACKOFF and due_ns is not None and due_ns <= now_ns:
                self._start(child, now_ns)

    def _start(self, child: _Child, now_ns: int) -> None:
        try:
            process = self._spawn(child.spec)
        except OSError as exc:  # e.g. a missing executable: retried like a crash
            child.started_ns = now_ns
            self._failed(child, f"failed to start: {exc}", now_ns)
            return
        child.process = process
        child.started_ns = now_ns
        child.status.state = ChildState.RUNNING
        child.status.pid = process.pid
        child.status.starts += 1
        child.status.next_start_ns = None
        log.info(
            "%s: started (pid %d, start %d)", child.spec.name, process.pid, child.status.starts
        )

    def _reap_exited(self) -> None:
        for child in self._children:
            if child.process is None:
                continue
            returncode = child.process.poll()  # also reaps it: no zombie
            if returncode is not None:
                self._exited(child, returncode)

    def _exited(self, child: _Child, returncode: int) -> None:
        now_ns = self._clock.monotonic_ns()
        reason = describe_exit(returncode)
        if returncode == 0:
            log.info("%s: finished (%s); not restarting", child.spec.name, reason)
            self._mark_stopped(child, reason)
            return
        if returncode != EXIT_CANNOT_BIND:
            child.bind_failures = 0
            self._failed(child, reason, now_ns)
            return
        child.bind_failures += 1
        reason = f"cannot bind its endpoint ({reason})"
        if child.bind_failures < self._params.bind_attempts:
            self._failed(child, reason, now_ns)
            return
        self._mark_stopped(child, reason)
        child.status.state = ChildState.FAILED
        log.error(
            "%s: %s %d times in a row; giving up on it (the log above names the endpoint)",
            child.spec.name,
            reason,
            child.bind_failures,
        )

    def _failed(self, child: _Child, reason: str, now_ns: int) -> None:
        uptime_s = (now_ns - child.started_ns) / 1e9
        if uptime_s >= self._params.stable_after_s:
            child.backoff_s = self._params.backoff_initial_s  # it was healthy: a fresh failure
        delay_s = child.backoff_s
        child.backoff_s = min(2.0 * child.backoff_s, self._params.backoff_max_s)
        child.status.last_exit = reason
        self._schedule(child, now_ns + round(delay_s * 1e9))
        log.error(
            "%s: %s after %.1f s; restarting in %.2f s", child.spec.name, reason, uptime_s, delay_s
        )

    def _mark_stopped(self, child: _Child, reason: str | None) -> None:
        child.process = None
        child.status.state = ChildState.STOPPED
        child.status.pid = None
        child.status.next_start_ns = None
        if reason is not None:
            child.status.last_exit = reason

    def _idle_s(self) -> float:
        """How long to sleep: one poll interval, or less if a restart is due sooner."""
        idle_s = self._params.poll_interval_s
        now_ns = self._clock.monotonic_ns()
        for child in self._children:
            due_ns = child.status.next_start_ns
            if child.status.state is ChildState.BACKOFF and due_ns is not None:
                idle_s = min(idle_s, max(due_ns - now_ns, 0) / 1e9)
        return idle_s

    def _running(self) -> list[_Child]:
        return [c for c in self._children if c.process is not None]

    def _stop_all(self) -> None:
        """SIGTERM every running child, SIGKILL whoever is left after the timeout, reap all."""
        for child in self._children:
            if child.process is None and child.status.state is not ChildState.FAILED:
                self._mark_stopped(child, None)  # in backoff: just cancel the restart
        running = self._running()
        if not running:
            return
        log.info("stopping %d children", len(running))
        for child in running:
            assert child.process is not None
            with contextlib.suppress(ProcessLookupError):  # it exited since the last poll
                child.process.send_signal(signal.SIGTERM)
        deadline_ns = self._clock.monotonic_ns() + round(self._params.stop_timeout_s * 1e9)
        while running := self._running():
            for child in running:
                assert child.process is not None
                returncode = child.process.poll()
                if returncode is not None:
                    log.info("%s: stopped (%s)", child.spec.name, describe_exit(returncode))
                    self._mark_stopped(child, describe_exit(returncode))
            left_ns = deadline_ns - self._clock.monotonic_ns()
            if left_ns <= 0:
                break
            if self._running():
                self._clock.sleep(min(self._params.poll_interval_s, left_ns / 1e9))
        for child in self._running():
            self._kill(child)

    def _kill(self, child: _Child) -> None:
        process = child.process
        assert process is not None
        log.warning(
            "%s: still running %.1f s after SIGTERM; sending SIGKILL",
            child.spec.name,
            self._params.stop_timeout_s,
        )
        process.kill()
        try:
            # SIGKILL cannot be caught, but a process stuck in the kernel (D state, e.g. a
            # USB transfer) dies only when that returns: wait, but not forever.
            returncode = process.wait(timeout=max(self._params.stop_timeout_s, 1.0))
        except subprocess.TimeoutExpired:
            log.error("%s: pid %d did not die on SIGKILL", child.spec.name, process.pid)
            self._mark_stopped(child, "did not die on SIGKILL")
            return
        self._mark_stopped(child, describe_exit(returncode))


def die_with_parent(parent_pid: int) -> None:
    """Have the kernel send this process SIGTERM when its parent dies (Linux only).

    Called by a child at start-up, with the supervisor's pid, so that a supervisor killed by
    SIGKILL (which runs no clean-up) leaves no orphan holding a Kinect. The death signal fires
    when the thread that forked us exits; the supervisor starts no threads, so that is the
    supervisor itself. If the parent died before ``prctl`` ran, the kernel will never signal
    us, hence the ``getppid`` check afterwards.
    """
    if not sys.platform.startswith("linux"):
        log.warning("die_with_parent: not supported on %s; an orphan may survive", sys.platform)
        return
    libc = ctypes.CDLL(None, use_errno=True)
    rc = libc.prctl(
        ctypes.c_int(_PR_SET_PDEATHSIG),
        ctypes.c_ulong(signal.SIGTERM),
        ctypes.c_ulong(0),
        ctypes.c_ulong(0),
        ctypes.c_ulong(0),
    )
    if rc != 0:
        errno = ctypes.get_errno()
        raise OSError(errno, f"prctl(PR_SET_PDEATHSIG): {os.strerror(errno)}")
    if os.getppid() != parent_pid:
        log.warning("die_with_parent: parent %d is already gone; terminating", parent_pid)
        os.kill(os.getpid(), signal.SIGTERM)
