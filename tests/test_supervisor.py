"""The supervisor of ``kinectd run``: real child processes that crash, finish, ignore SIGTERM.

The restart policy (backoff doubling, cap, reset) is checked deterministically with a fake
spawn on a ManualClock; everything else runs real ``python -c`` children on the SystemClock
with small delays, bounded by generous deadlines rather than timing assertions.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from kinectd.clock import ManualClock, SystemClock
from kinectd.services.supervisor import (
    ChildSpec,
    ChildState,
    Process,
    Supervisor,
    SupervisorParams,
    popen_spawn,
)

FAST = SupervisorParams(
    backoff_initial_s=0.05,
    backoff_max_s=0.4,
    stable_after_s=10.0,
    stop_timeout_s=2.0,
    poll_interval_s=0.02,
)

# No core file: abort() must not litter the working directory.
ABORT = "import os, resource; resource.setrlimit(resource.RLIMIT_CORE, (0, 0)); os.abort()"
SLEEP = "import time; time.sleep(60)"
# The ready file is written only once the SIGTERM disposition is in place, so that the test
# never stops a child that has not yet got to ignore (or handle) SIGTERM.
IGNORE_TERM = (
    "import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
    "open(sys.argv[1], 'w').close(); time.sleep(60)"
)
HANDLE_TERM = (
    "import signal, sys, time; signal.signal(signal.SIGTERM, lambda *_: sys.exit(0)); "
    "open(sys.argv[1], 'w').close(); time.sleep(60)"
)
DEFAULT_TERM = "import sys, time; open(sys.argv[1], 'w').close(); time.sleep(60)"


def py(code: str, *args: str) -> tuple[str, ...]:
    return (sys.executable, "-c", code, *args)


def until(condition: Callable[[], bool], timeout_s: float = 30.0) -> Callable[[], bool]:
    """A should_stop that is true once ``condition()`` is, or after ``timeout_s`` anyway (so
    that a broken supervisor fails the test's assertions instead of hanging it)."""
    deadline = time.monotonic() + timeout_s
    return lambda: condition() or time.monotonic() > deadline


def gone(pid: int) -> bool:
    """True if ``pid`` no longer runs: no such process, or a zombie nobody reaped yet."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    state = next(line for line in status.splitlines() if line.startswith("State:"))
    return state.split()[1] == "Z"


class Recorder:
    """popen_spawn that keeps every process it started, to check they were all reaped."""

    def __init__(self) -> None:
        self.processes: list[subprocess.Popen[bytes]] = []

    def __call__(self, spec: ChildSpec) -> Process:
        process = popen_spawn(spec)
        assert isinstance(process, subprocess.Popen)
        self.processes.append(process)
        return process

    def kill_leftovers(self) -> None:
        for process in self.processes:
            if process.poll() is None:
                process.kill()
                process.wait()


@pytest.fixture
def recorder() -> Iterator[Recorder]:
    rec = Recorder()
    yield rec
    rec.kill_leftovers()


def test_aborting_child_is_restarted_while_healthy_sibling_keeps_running(
    recorder: Recorder, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="kinectd.services.supervisor")
    specs = [ChildSpec("crasher", py(ABORT)), ChildSpec("healthy", py(SLEEP))]
    sup = Supervisor(specs, SystemClock(), FAST, spawn=recorder)
    healthy_pids: set[int] = set()

    def crashed_three_times() -> bool:
        crasher, healthy = sup.status()
        if healthy.pid is not None:
            healthy_pids.add(healthy.pid)
        return crasher.starts >= 3 and crasher.last_exit == "killed by SIGABRT"

    sup.run(until(crashed_three_times))

    crasher, healthy = sup.status()
    assert crasher.starts >= 3
    # The stop sequence may catch the crasher restarted once more (then SIGTERM ends it):
    # its aborts are counted in the log below, not by its last exit. Three starts are two
    # aborts, each followed by a restart.
    assert crasher.last_exit in ("killed by SIGABRT", "killed by SIGTERM")
    assert healthy.starts == 1
    assert len(healthy_pids) == 1  # the sibling was never restarted
    assert healthy.last_exit == "killed by SIGTERM"  # by the stop sequence, not before
    assert [s.state for s in sup.status()] == [ChildState.STOPPED, ChildState.STOPPED]
    errors = [r for r in caplog.records if r.levelno == logging.ERROR]
    aborts = [r for r in errors if "crasher" in r.getMessage() and "SIGABRT" in r.getMessage()]
    assert len(aborts) >= 2
    assert all(p.poll() is not None for p in recorder.processes)


class FakeProcess:
    """Lives ``lifetime_s`` on the ManualClock, then exits with ``exit_code``."""

    def __init__(
        self, clock: ManualClock, pid: int, lifetime_s: float, deaths_ns: list[int]
    ) -> None:
        self.pid = pid
        self.returncode: int | None = None
        self._clock = clock
        self._end_ns = clock.monotonic_ns() + round(lifetime_s * 1e9)
        self._deaths_ns = deaths_ns
        self.ignore_term = False

    def poll(self) -> int | None:
        if self.returncode is None and self._clock.monotonic_ns() >= self._end_ns:
            self.returncode = 1
            self._deaths_ns.append(self._clock.monotonic_ns())
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.returncode is None and not (sig == signal.SIGTERM and self.ignore_term):
            self.returncode = -sig

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def wait(self, timeout: float | None = None) -> int:
        assert self.returncode is not None, "the fake only waits for a dead process"
        return self.returncode


class FakeSpawner:
    """Hands out FakeProcesses with the given lifetimes, then ones that run 'forever'."""

    def __init__(self, clock: ManualClock, lifetimes_s: list[float]) -> None:
        self.clock = clock
        self.lifetimes_s = lifetimes_s
        self.spawns_ns: list[int] = []
        self.deaths_ns: list[int] = []
        self.processes: list[FakeProcess] = []

    def __call__(self, spec: ChildSpec) -> Process:
        n = len(self.spawns_ns)
        lifetime_s = self.lifetimes_s[n] if n < len(self.lifetimes_s) else 1e6
        self.spawns_ns.append(self.clock.monotonic_ns())
        process = FakeProcess(self.clock, 1000 + n, lifetime_s, self.deaths_ns)
        self.processes.append(process)
        return process

    def delays_s(self) -> list[float]:
        """From each death to the next start."""
        pairs = zip(self.deaths_ns, self.spawns_ns[1:], strict=False)
        return [(start - death) / 1e9 for death, start in pairs]


@pytest.mark.parametrize(
    ("lifetimes_s", "expected_delays_s"),
    [
        pytest.param([0.0] * 7, [0.5, 1.0, 2.0, 4.0, 4.0, 4.0, 4.0], id="doubling-capped"),
        pytest.param([0.0, 0.0, 0.0, 15.0, 0.0], [0.5, 1.0, 2.0, 0.5, 1.0], id="reset-if-stable"),
        pytest.param([0.0, 0.0, 5.0, 0.0], [0.5, 1.0, 2.0, 4.0], id="no-reset-if-short"),
    ],
)
def test_backoff_doubles_caps_and_resets_after_a_stable_run(
    lifetimes_s: list[float], expected_delays_s: list[float]
) -> None:
    clock = ManualClock()
    spawner = FakeSpawner(clock, lifetimes_s)
    params = SupervisorParams(backoff_initial_s=0.5, backoff_max_s=4.0, stable_after_s=10.0)
    sup = Supervisor([ChildSpec("k0", ("capture",))], clock, params, spawn=spawner)

    sup.run(should_stop=lambda: len(spawner.spawns_ns) > len(lifetimes_s))

    assert spawner.delays_s() == pytest.approx(expected_delays_s, abs=1e-9)
    assert all(0.0 < s <= params.poll_interval_s + 1e-12 for s in clock.slept_s)  # no busy loop
    (status,) = sup.status()
    assert status.starts == len(lifetimes_s) + 1
    assert status.last_exit == "killed by SIGTERM"
    assert status.state is ChildState.STOPPED


def test_stop_sigkills_a_fake_that_ignores_sigterm_after_the_timeout() -> None:
    clock = ManualClock()
    spawner = FakeSpawner(clock, [])
    params = SupervisorParams(stop_timeout_s=3.0)
    sup = Supervisor([ChildSpec("k0", ("capture",))], clock, params, spawn=spawner)
    slept_before_stop: list[int] = []

    def stop_after_start() -> bool:
        if spawner.processes:
            spawner.processes[0].ignore_term = True
            slept_before_stop.append(len(clock.slept_s))
            return True
        return False

    sup.run(should_stop=stop_after_start)

    stop_sleeps_s = clock.slept_s[slept_before_stop[0] :]
    assert sum(stop_sleeps_s) == pytest.approx(3.0)  # the whole stop timeout, then SIGKILL
    assert sup.status()[0].last_exit == "killed by SIGKILL"


def test_child_that_exits_zero_is_not_restarted_and_run_returns(
    recorder: Recorder, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="kinectd.services.supervisor")
    specs = [
        ChildSpec("replay.k0", py("pass")),
        ChildSpec("replay.k1", py("import time; time.sleep(0.2)")),
    ]
    sup = Supervisor(specs, SystemClock(), FAST, spawn=recorder)
    timed_out = until(lambda: False)

    sup.run(should_stop=timed_out)  # returns by itself once both have finished

    assert not timed_out()
    for status in sup.status():
        assert status.state is ChildState.STOPPED
        assert status.starts == 1
        assert status.last_exit == "exit code 0"
        assert status.pid is None
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]
    assert sum("finished" in r.getMessage() for r in caplog.records) >= 2
    assert len(recorder.processes) == 2


def test_stop_terminates_then_kills_and_reaps_every_child(
    recorder: Recorder, tmp_path: Path
) -> None:
    ready = {name: tmp_path / f"{name}.ready" for name in ("stubborn", "polite", "plain")}
    specs = [
        ChildSpec("stubborn", py(IGNORE_TERM, str(ready["stubborn"]))),
        ChildSpec("polite", py(HANDLE_TERM, str(ready["polite"]))),
        ChildSpec("plain", py(DEFAULT_TERM, str(ready["plain"]))),
    ]
    params = SupervisorParams(stop_timeout_s=1.0, poll_interval_s=0.02)
    sup = Supervisor(specs, SystemClock(), params, spawn=recorder)
    sup.run(until(lambda: all(p.exists() for p in ready.values())))

    exits = {s.name: s.last_exit for s in sup.status()}
    assert exits == {
        "stubborn": "killed by SIGKILL",
        "polite": "exit code 0",
        "plain": "killed by SIGTERM",
    }
    assert len(recorder.processes) == 3
    for process in recorder.processes:
        assert process.poll() is not None  # reaped by the supervisor: no zombie
        with pytest.raises(ProcessLookupError):
            os.kill(process.pid, 0)


def test_spawn_failure_is_retried_with_backoff() -> None:
    clock = ManualClock()
    attempts_ns: list[int] = []

    def spawn(spec: ChildSpec) -> Process:
        attempts_ns.append(clock.monotonic_ns())
        return popen_spawn(spec)  # raises FileNotFoundError

    params = SupervisorParams(backoff_initial_s=0.5, backoff_max_s=30.0)
    sup = Supervisor([ChildSpec("k0", ("/nonexistent/kinectd-test",))], clock, params, spawn)

    sup.run(should_stop=lambda: len(attempts_ns) >= 4)

    assert [(b - a) / 1e9 for a, b in itertools.pairwise(attempts_ns)] == [0.5, 1.0, 2.0]
    (status,) = sup.status()
    assert status.starts == 0
    assert status.last_exit.startswith("failed to start")


def test_params_reject_zero_delays() -> None:
    with pytest.raises(ValueError, match="positive"):
        SupervisorParams(poll_interval_s=0.0)
    with pytest.raises(ValueError, match="backoff_max_s"):
        SupervisorParams(backoff_initial_s=2.0, backoff_max_s=1.0)


# The grandchild: asks for SIGTERM on its parent's death, then publishes its pid atomically.
GRANDCHILD = (
    "import os, sys, time; from kinectd.services.supervisor import die_with_parent; "
    "die_with_parent(os.getppid()); "
    "open(sys.argv[1] + '.tmp', 'w').write(str(os.getpid())); "
    "os.rename(sys.argv[1] + '.tmp', sys.argv[1]); time.sleep(60)"
)
MIDDLE = "import subprocess, sys; subprocess.Popen([sys.executable, '-c', *sys.argv[1:]]).wait()"


def test_die_with_parent_ends_the_child_when_its_parent_is_sigkilled(tmp_path: Path) -> None:
    pid_file = tmp_path / "grandchild.pid"
    middle = subprocess.Popen(py(MIDDLE, GRANDCHILD, str(pid_file)), stdin=subprocess.DEVNULL)
    pid: int | None = None
    try:
        deadline = time.monotonic() + 30.0
        while not pid_file.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        pid = int(pid_file.read_text())
        middle.kill()
        middle.wait()
        deadline = time.monotonic() + 30.0
        while not gone(pid) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert gone(pid)
    finally:
        if middle.poll() is None:
            middle.kill()
            middle.wait()
        if pid is not None and not gone(pid):
            os.kill(pid, signal.SIGKILL)
        if pid is not None:  # reap it if this process is the subreaper that inherited it
            with contextlib.suppress(ChildProcessError):
                os.waitpid(pid, os.WNOHANG)


def test_die_with_parent_terminates_at_once_if_the_parent_is_already_gone() -> None:
    # pid 0 is never our parent: as if the supervisor had died before prctl ran.
    code = "import time; from kinectd.services.supervisor import die_with_parent; "
    code += "die_with_parent(0); time.sleep(10)"
    child = subprocess.run(py(code), stdin=subprocess.DEVNULL, timeout=30.0, check=False)
    assert child.returncode == -signal.SIGTERM
