"""The 3D view in worker processes: each hosts a viser server and the drags' IK for a share of the participants.

A Python process runs one thread of Python at a time (the GIL). With the 3D view in the API's process, the
drags' turns, viser's event loop and the API took turns on one core while the machine's other cores stood idle
(measured with 12 participants dragging: the server used 1.07 of 2 cores; see ``docs/crowd.md``).
:class:`ArmWorkers` starts ``workers`` processes, each with an :class:`~asqrl.study.arm.view.ArmView` of its own
on its own 127.0.0.1 port, and puts participant ``n``'s scene in worker ``n mod workers``. The API's process
keeps what the relay needs on every frame (the view keys, the sockets relayed on them and their budgets:
:class:`~asqrl.study.arm.admission.Sockets`, so a revoked key closes its tabs without asking a worker) and
calls everything else in the participant's worker over a pipe: one message each way, the answer awaited at
most :data:`CALL_TIMEOUT` seconds.

A worker that ends (killed, out of memory, a fault in a native library) is started again, and only its own
participants notice: their calls are refused with :class:`Unavailable` (a 503) until it is up, their tabs'
viser clients reconnect to the new one with the same view key, and the scene comes back as their screen had it
(the explanation shown, the handles, the chosen target) with the arm at the start. A take that worker held is
lost; each such participant gets a ``3D view restarted`` event. A worker that keeps ending is started again at
most every :data:`RESTART_BACKOFF` seconds. Workers end with the API's process: :meth:`ArmWorkers.close`, or
:meth:`ArmWorkers.kill` when it ends itself past its exit deadline, or, if that process is killed, when their pipe
closes.
"""

from __future__ import annotations

import itertools
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from multiprocessing.connection import Connection
from pathlib import Path

from ...errors import AsqError
from .admission import Sockets
from .relay import Intake
from .drag import TARGET_TOLERANCE

log = logging.getLogger("asqrl.study")

#: what the API's process may call in a worker, by name (never anything a message names beyond these)
CALLS = frozenset({"admit", "forget", "claim", "open_screen", "revoke", "take", "submitted", "state", "record", "play",
                   "show_pair", "forget_rollout", "reset_camera", "explain", "grabbable", "choose", "at_target"})
#: ArmView's public methods that the web layer never calls, so the front offers none of them: the view's own
#: drawing and keys (``move`` is a drag's, ``session`` the process's own state), and a worker's ``restore``
WORKER_ONLY = frozenset({"default_camera", "key_for", "move", "restore", "session"})
CALL_TIMEOUT = 10.0  # s: a call not answered by then is refused (503), never waited on for ever
START_TIMEOUT = 120.0  # s: a worker's start (imports, the URDF, the IK's map: about 3 s when the cache is warm)
CLOSE_TIMEOUT = 3.0  # s: what close() waits for the workers to end before it kills them
CALL_THREADS = 4  # a worker's threads that take calls (a call is milliseconds; a play starts a thread of its own)
RESTART_BACKOFF = 5.0  # s: a worker that ended within this of its start waits this long before the next


class Unavailable(AsqError):
    """The participant's 3D view is being started again after its process ended: try again in a few seconds."""


def default_workers() -> int:
    """How many worker processes ``serve`` starts by default: one a core, at most 4 (each costs ~150 MiB)."""
    return max(1, min(4, os.cpu_count() or 1))


def _restore(view, participant: int, key: str, tab: str | None, shown: dict) -> None:
    """A new worker takes up a participant of one that ended: their key and tab, and what their screen shows."""
    view.restore(participant, key, tab)
    if "explain" in shown:
        view.explain(participant, shown["explain"])
    if "grabbable" in shown:
        view.grabbable(participant, shown["grabbable"])
    if "choose" in shown:
        view.choose(participant, shown["choose"])


def _work(fd: int) -> None:
    """A worker process's main (``python -m asqrl.study.arm.workers FD``, ``FD`` its end of the pipe): the arm and
    the tolerance come first on it, then the API process's calls on an ArmView until the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole process group: the API ends us
    from multiprocessing.connection import Connection

    from .view import ArmView

    conn = Connection(fd)
    try:
        arm, tolerance = conn.recv()
    except (EOFError, OSError):
        return
    view = ArmView(arm, tolerance)
    sending = threading.Lock()

    def send(message: tuple) -> None:
        with sending:
            conn.send(message)

    view.on_event = lambda participant, event, detail="": send(("event", participant, event, detail))
    calls = ThreadPoolExecutor(CALL_THREADS, thread_name_prefix="asq-worker-call")

    def answer(ident: int | None, name: str, args: tuple) -> None:
        try:
            value = getattr(view, name)(*args)
            reply = ("reply", ident, "ok", value)
        except AsqError as exc:
            reply = ("reply", ident, "refused", str(exc))
        except Exception as exc:  # a fault in one call: logged here, a RuntimeError for the caller
            log.exception("3D view worker: %s", name)
            reply = ("reply", ident, "failed", f"{type(exc).__name__}: {exc}")
        if ident is not None:
            try:
                send(reply)
            except OSError:  # the API's process is gone
                pass

    send(("ready", view.port, os.getpid()))
    try:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):  # the API's process ended, or closed its end
                break
            if message is None:
                break
            ident, name, args = message
            if name == "tolerance":
                view.tolerance = float(args[0])
            elif name == "restore":  # here, not on a thread: done before any call sent after it
                try:
                    _restore(view, *args)
                except Exception:  # that participant's scene starts plain; the others are taken up still
                    log.exception("3D view worker: taking up participant %s", args[0])
            elif name in CALLS:
                calls.submit(answer, ident, name, tuple(args))
    finally:
        calls.shutdown(wait=False, cancel_futures=True)
        view.close()


class _Worker:
    """One worker slot: its process (replaced when it ends), its pipe, and the calls awaiting an answer."""

    def __init__(self, index: int) -> None:
        self.index = index
        self.process = None
        self.conn = None
        self.port = 0
        self.pid = 0
        self.started = 0.0
        self.up = threading.Event()
        self.lock = threading.Lock()  # sends, and the pending calls
        self.pending: dict[int, Future] = {}


class ArmWorkers(Sockets):
    """The 3D view in ``workers`` processes, with the interface of :class:`~asqrl.study.arm.view.ArmView` that
    the web layer uses; see the module's docstring."""

    def __init__(self, arm, workers: int | None = None, tolerance: float = TARGET_TOLERANCE) -> None:
        try:
            import viser  # noqa: F401
            import yourdfpy  # noqa: F401
        except ImportError:
            raise AsqError("the arm in the browser needs viser and yourdfpy: pip install 'asqrl[study]'") from None
        count = default_workers() if workers is None else int(workers)
        if count < 1:
            raise AsqError(f"the 3D view needs at least one worker process, not {count}")
        self.arm, self._tolerance = arm, float(tolerance)
        self._keys: dict[str, int] = {}
        self._sockets: dict[int, dict] = {}
        self._inbound: dict[int, dict] = {}
        self.intake = Intake()  # what the relay reads from all tabs together (see Sockets)
        self._lock = threading.RLock()
        self._tabs: dict[int, str] = {}  # participant -> the tab that drives their arm (claim)
        self._shown: dict[int, dict] = {}  # participant -> what their screen last had the view show
        self._secrets: dict[str, int] = {}  # relay secret -> the participant it admits (forget finds the worker)
        self._ids = itertools.count()
        self._closing = False
        #: called with (participant, event, detail) for what the events log keeps, from the workers' events
        self.on_event = None
        self.restarts = 0  # workers started again (tests and benchmarks read it)
        self._workers = [_Worker(i) for i in range(count)]
        try:
            for worker in self._workers:  # all at once: each start is mostly imports
                self._spawn(worker)
            for worker in self._workers:
                self._await_ready(worker)
                worker.up.set()
        except BaseException:
            self._closing = True
            self._end_processes()
            raise
        self._readers = [threading.Thread(target=self._read, args=(worker,), name=f"asq-arm-worker-{worker.index}",
                                          daemon=True) for worker in self._workers]
        for reader in self._readers:
            reader.start()

    # -- processes ------------------------------------------------------------------------------------------------

    def _spawn(self, worker: _Worker) -> None:
        """Start ``worker``'s process: a fresh interpreter (never a fork of this process and its threads, and
        unlike multiprocessing's spawn, no import of the caller's ``__main__``), its pipe a socket it inherits."""
        worker.started = time.monotonic()
        ours, theirs = socket.socketpair()
        env = dict(os.environ)
        package = str(Path(__file__).resolve().parents[3])  # where this asqrl is imported from, first on its path
        env["PYTHONPATH"] = os.pathsep.join([package, *filter(None, [env.get("PYTHONPATH")])])
        try:
            process = subprocess.Popen([sys.executable, "-m", "asqrl.study.arm.workers", str(theirs.fileno())],
                                       pass_fds=(theirs.fileno(),), env=env, stdin=subprocess.DEVNULL)
        finally:
            theirs.close()
        conn = Connection(ours.detach())
        worker.process, worker.conn = process, conn
        conn.send((self.arm, self._tolerance))

    def _await_ready(self, worker: _Worker) -> None:
        try:
            deadline = time.monotonic() + START_TIMEOUT
            while not worker.conn.poll(0.1):  # in slices: a close meanwhile need not wait for the start
                if self._closing:
                    raise AsqError("the 3D view is closing")
                if time.monotonic() > deadline:
                    raise AsqError(f"the 3D view's worker process {worker.index} did not start within "
                                   f"{START_TIMEOUT:.0f} s")
            kind, port, pid = worker.conn.recv()
        except (EOFError, OSError):
            raise AsqError(f"the 3D view's worker process {worker.index} ended as it started (its error is "
                           "above)") from None
        worker.port, worker.pid = int(port), int(pid)

    def _read(self, worker: _Worker) -> None:
        """A worker's answers and events, for as long as the view runs; a worker that ends is started again."""
        while True:
            try:
                message = worker.conn.recv()
            except (EOFError, OSError):
                if self._closing:
                    return
                self._restart(worker)
                if self._closing:
                    return
                continue
            if message[0] == "reply":
                _, ident, outcome, value = message
                with worker.lock:
                    future = worker.pending.pop(ident, None)
                if future is None:
                    continue
                if outcome == "ok":
                    future.set_result(value)
                elif outcome == "refused":
                    future.set_exception(AsqError(value))
                else:
                    future.set_exception(RuntimeError(f"3D view worker: {value}"))
            elif message[0] == "event" and self.on_event is not None:
                try:
                    self.on_event(*message[1:])
                except Exception:  # an event that cannot be kept must not stop this worker's answers
                    log.exception("3D view: an event of worker %s", worker.index)

    def _restart(self, worker: _Worker) -> None:
        """``worker``'s process ended: refuse its calls, start it again, and give it back its participants."""
        with worker.lock:
            worker.up.clear()
            failed, worker.pending = worker.pending, {}
        for future in failed.values():
            future.set_exception(Unavailable("the 3D view is starting again after a fault; try again in a few "
                                             "seconds"))
        try:
            code = worker.process.wait(2.0)
        except subprocess.TimeoutExpired:  # its pipe closed but it lives on (hung): it is replaced all the same
            worker.process.kill()
            code = worker.process.wait()
        log.warning("3D view: worker process %s (pid %s) ended (exit code %s); starting it again",
                    worker.index, worker.pid, code)
        with self._lock:
            theirs = sorted({who for who in self._keys.values() if self._route(who) is worker})
        for participant in theirs:
            self._event(participant, "3D view restarted", "its worker process ended: the arm is back at the start "
                                                           "and a take not yet submitted is lost")
        while not self._closing:
            wait = RESTART_BACKOFF - (time.monotonic() - worker.started)
            if wait > 0:  # it ended soon after it started: do not start it in a tight loop
                time.sleep(wait)
            if self._closing:
                return
            try:
                worker.conn.close()
                self._spawn(worker)
                self._await_ready(worker)
                break
            except (AsqError, OSError) as exc:  # it did not start (its error is above): try again after a pause
                log.warning("3D view: %s", exc)
                if worker.process is not None and worker.process.poll() is None:
                    worker.process.kill()
                    worker.process.wait()
        self.restarts += 1
        with self._lock:
            again = [(who, key, self._tabs.get(who), dict(self._shown.get(who, {})))
                     for key, who in self._keys.items() if self._route(who) is worker]
        with worker.lock:
            try:
                for args in again:  # taken up before the calls that come once it is up
                    worker.conn.send((None, "restore", args))
            except OSError:  # it ended already: the reader finds its pipe closed and starts it again
                return
            worker.up.set()

    def _end_processes(self) -> None:
        for worker in self._workers:
            try:
                if worker.conn is not None:
                    worker.conn.send(None)
            except (OSError, ValueError):
                pass
        deadline = time.monotonic() + CLOSE_TIMEOUT
        for worker in self._workers:
            if worker.process is not None:
                try:
                    worker.process.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass
        for worker in self._workers:
            if worker.process is not None and worker.process.poll() is None:
                worker.process.kill()
                worker.process.wait(1.0)
            if worker.conn is not None:
                worker.conn.close()

    def close(self) -> None:
        """Stop every worker (what each has queued is dropped, not run), within :data:`CLOSE_TIMEOUT` seconds."""
        self._closing = True
        self._end_processes()

    def kill(self) -> None:
        """End every worker at once (SIGKILL), waiting for none: what the server does past its exit deadline
        (:data:`asqrl.study.server.EXIT_DEADLINE`) before it ends itself, so that no worker outlives it."""
        self._closing = True
        for worker in self._workers:
            if worker.process is not None and worker.process.poll() is None:
                worker.process.kill()

    def pids(self) -> list[int]:
        """The worker processes' ids (tests and benchmarks read them)."""
        return [worker.pid for worker in self._workers]

    # -- calls -----------------------------------------------------------------------------------------------------

    def _route(self, participant: int) -> _Worker:
        return self._workers[int(participant) % len(self._workers)]

    def _call(self, participant: int, name: str, *args):
        worker = self._route(participant)
        future: Future = Future()
        ident = next(self._ids)
        with worker.lock:
            if not worker.up.is_set():
                raise Unavailable("the 3D view is starting again after a fault; try again in a few seconds")
            worker.pending[ident] = future
            try:
                worker.conn.send((ident, name, args))
            except (OSError, ValueError):
                worker.pending.pop(ident, None)
                raise Unavailable("the 3D view is starting again after a fault; try again in a few seconds") from None
        try:
            return future.result(CALL_TIMEOUT)
        except TimeoutError:
            with worker.lock:
                worker.pending.pop(ident, None)
            raise Unavailable(f"the 3D view did not answer within {CALL_TIMEOUT:.0f} s; try again") from None

    def _event(self, participant: int, event: str, detail: str) -> None:
        if self.on_event is not None:
            try:
                self.on_event(participant, event, detail)
            except Exception:
                log.exception("3D view: an event of participant %s", participant)

    @property
    def tolerance(self) -> float:
        """Metres: how near a target the cup shows "At C" (the study's target tolerance), in every worker."""
        return self._tolerance

    @tolerance.setter
    def tolerance(self, value: float) -> None:
        self._tolerance = float(value)
        for worker in self._workers:
            with worker.lock:
                if worker.up.is_set():
                    try:
                        worker.conn.send((None, "tolerance", (self._tolerance,)))
                    except (OSError, ValueError):  # it just ended: its next start is given the new tolerance
                        pass

    def port_of(self, participant: int) -> int:
        worker = self._route(participant)
        if not worker.up.is_set():
            raise Unavailable("the 3D view is starting again after a fault")
        return worker.port

    def admit(self, participant: int, key: str = "") -> str:
        """A relay secret for ``participant``'s tab on view ``key``, from the worker that shows their scene."""
        secret = self._call(participant, "admit", participant, key)
        with self._lock:
            self._secrets[secret] = participant
        return secret

    def forget(self, secret: str) -> None:
        with self._lock:
            participant = self._secrets.pop(secret, None)
        if participant is None:
            return
        worker = self._route(participant)
        with worker.lock:
            if worker.up.is_set():
                try:
                    worker.conn.send((None, "forget", (secret,)))
                except (OSError, ValueError):
                    pass

    def claim(self, participant: int, tab: str | None) -> str:
        """Tab ``tab`` drives the participant's arm (see :meth:`ArmView.claim`); returns its view key."""
        key = self._call(participant, "claim", participant, tab)
        self._claimed(participant, tab, key)
        return key

    def _claimed(self, participant: int, tab: str | None, key: str) -> None:
        with self._lock:
            stops = self._drop_keys(participant, keep=key)  # another tab took over: the old key's tabs close
            self._keys[key] = participant
            if tab is not None:
                self._tabs[participant] = tab
        for stop in stops:
            stop()

    def open_screen(self, participant: int, tab: str | None, visual: dict | None, grabbable: bool,
                    target: str | None, keep_rollout: bool) -> tuple[str, dict, dict | None]:
        """See :meth:`ArmView.open_screen`: one round trip to the participant's worker."""
        key, state, take = self._call(participant, "open_screen", participant, tab, visual, grabbable, target,
                                      keep_rollout)
        self._claimed(participant, tab, key)
        for what, value in (("explain", visual), ("grabbable", grabbable), ("choose", target)):
            self._remember(participant, what, value)
        return key, state, take

    def revoke(self, participant: int) -> None:
        """The participant's view key stops working here at once, whether their worker answers or not."""
        with self._lock:
            stops = self._drop_keys(participant)
            self._secrets = {s: who for s, who in self._secrets.items() if who != participant}
        for stop in stops:
            stop()
        try:
            self._call(participant, "revoke", participant)
        except Unavailable:  # a worker started again takes up only the keys kept here: this one is gone
            pass

    def drives(self, participant: int, tab: str | None) -> bool:
        with self._lock:
            return tab is None or self._tabs.get(participant) in (None, tab)

    def take(self, participant: int) -> dict | None:
        return self._call(participant, "take", participant)

    def submitted(self, participant: int) -> None:
        self._call(participant, "submitted", participant)

    def state(self, participant: int) -> dict:
        return self._call(participant, "state", participant)

    def record(self, participant: int, action: str, discard: bool = False) -> dict:
        return self._call(participant, "record", participant, action, discard)

    def play(self, participant: int, t: list[float], q: list[list[float]]) -> None:
        self._call(participant, "play", participant, t, q)

    def show_pair(self, participant: int) -> None:
        self._call(participant, "show_pair", participant)

    def forget_rollout(self, participant: int) -> None:
        self._call(participant, "forget_rollout", participant)

    def reset_camera(self, participant: int) -> None:
        self._call(participant, "reset_camera", participant)

    def at_target(self, participant: int) -> str | None:
        return self._call(participant, "at_target", participant)

    def _remember(self, participant: int, what: str, value) -> None:
        with self._lock:
            self._shown.setdefault(participant, {})[what] = value

    def explain(self, participant: int, visual: dict | None) -> bool:
        changed = self._call(participant, "explain", participant, visual)
        self._remember(participant, "explain", visual)
        return changed

    def grabbable(self, participant: int, on: bool) -> None:
        self._call(participant, "grabbable", participant, on)
        self._remember(participant, "grabbable", on)

    def choose(self, participant: int, target: str | None) -> None:
        self._call(participant, "choose", participant, target)
        self._remember(participant, "choose", target)


if __name__ == "__main__":
    _work(int(sys.argv[1]))
