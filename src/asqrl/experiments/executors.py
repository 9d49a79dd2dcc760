"""Run one function over many tasks: in this process, in forked local processes, or on Ray.

An executor knows nothing of episodes. It gets a function ``fn(context, task)``,
a ``context`` shared by every task (large: a trajectory pool; each worker gets
it once, never once per task) and the tasks, and yields ``(index, result)`` as
tasks finish, in any order. Callers that need an order sort by index. A new
executor (Dask, say) is one more class with this ``map`` method.

Nothing here is module-level state: forked workers inherit the context as an
argument of their process, Ray workers read it from the object store.
"""

from __future__ import annotations

import multiprocessing
import os
import multiprocessing.connection
import pickle
import signal
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from ..errors import AsqError

Task = Any
Job = Callable[[Any, Task], Any]


class Executor(Protocol):
    """Runs ``fn(context, task)`` for every task; yields (index in ``tasks``, result) as they finish."""

    def map(self, fn: Job, context: Any, tasks: Sequence[Task]) -> Iterator[tuple[int, Any]]: ...


@dataclass(frozen=True)
class Serial:
    """One task after the other, in this process."""

    def map(self, fn: Job, context: Any, tasks: Sequence[Task]) -> Iterator[tuple[int, Any]]:
        for i, task in enumerate(tasks):
            yield i, fn(context, task)


class WorkerTraceback(Exception):
    """The traceback of an error raised in a worker process, attached as the re-raised error's cause."""


def _portable(exc: Exception) -> Exception:
    """``exc`` if it survives pickling, else a RuntimeError with the same message."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")


def _worker_loop(conn, fn: Job, context: Any) -> None:
    """A forked worker: run the tasks sent down ``conn`` until it sends ``None`` or goes away."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle, and to report once
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if message is None:
            return
        index, task = message
        try:
            conn.send(("ok", index, fn(context, task), None))
        except Exception as exc:  # reported by the parent, which stops the sweep
            conn.send(("error", index, _portable(exc), traceback.format_exc()))


def _died() -> AsqError:
    return AsqError("a worker process died (out of memory?); run the same command again to resume")


@dataclass(frozen=True)
class LocalProcesses:
    """``jobs`` forked worker processes on this machine (in-process when ``jobs`` is 1).

    Each worker has its own pipe and gets one task at a time, so there is no
    shared queue or lock to leave behind: however the run stops (Ctrl-C, an
    error, a worker killed), the workers are killed and joined before ``map``
    returns. An error in a worker is raised here with the worker's traceback as
    its cause. The context reaches the workers by fork, never by pickling.
    """

    jobs: int = 1

    def map(self, fn: Job, context: Any, tasks: Sequence[Task]) -> Iterator[tuple[int, Any]]:
        if self.jobs <= 1 or len(tasks) <= 1:
            yield from Serial().map(fn, context, tasks)
            return
        fork = multiprocessing.get_context("fork")
        workers = []
        try:
            for _ in range(min(self.jobs, len(tasks))):
                parent_end, child_end = fork.Pipe()
                process = fork.Process(target=_worker_loop, args=(child_end, fn, context), daemon=True)
                process.start()
                child_end.close()
                workers.append((process, parent_end))
            pending = list(reversed(list(enumerate(tasks))))
            busy = set()

            def give(conn, message) -> None:
                try:
                    conn.send(message)
                except OSError:
                    raise _died() from None

            for _, conn in workers:
                give(conn, pending.pop())
                busy.add(conn)
            while busy:
                for conn in multiprocessing.connection.wait(list(busy)):
                    try:
                        status, index, payload, remote = conn.recv()
                    except (EOFError, OSError):
                        raise _died() from None
                    if status == "error":
                        raise payload from WorkerTraceback(remote)
                    if pending:
                        give(conn, pending.pop())
                    else:
                        give(conn, None)
                        busy.discard(conn)
                    yield index, payload
        finally:
            for process, conn in workers:
                if process.is_alive():
                    process.kill()
                process.join()
                conn.close()


def ray_address(address: str | None = None) -> str | None:
    """The cluster to connect to: ``address``, else ``$RAY_ADDRESS`` (as Ray itself reads it), else none."""
    return address or os.environ.get("RAY_ADDRESS") or None


@dataclass(frozen=True)
class Ray:
    """Tasks as Ray tasks: on an existing cluster when there is an address (``address``, else
    ``$RAY_ADDRESS``), else on a private local instance with ``jobs`` CPUs.

    Connected to a cluster, nothing about resources is passed: the cluster's CPUs
    decide the parallelism. The context is put in the object store once and every
    task reads it from there; tasks touch no file and results come back to the
    caller, so workers may be on other machines (with asqrl installed).
    """

    jobs: int = 1
    address: str | None = None

    def map(self, fn: Job, context: Any, tasks: Sequence[Task]) -> Iterator[tuple[int, Any]]:
        if not tasks:
            return
        try:
            import ray
        except ImportError:
            raise AsqError("the ray executor needs Ray: pip install 'asqrl[ray]'") from None
        if not ray.is_initialized():
            address = ray_address(self.address)
            if address:
                try:
                    ray.init(address=address, log_to_driver=False)
                except (ConnectionError, ValueError, RuntimeError) as exc:
                    raise AsqError(f"cannot connect to the Ray cluster at {address!r}: "
                                   f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
            else:
                ray.init(num_cpus=self.jobs, include_dashboard=False, log_to_driver=False)
        remote = ray.remote(_indexed)
        shared = ray.put(context)
        pending = [remote.remote(fn, shared, i, task) for i, task in enumerate(tasks)]
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                yield ray.get(ready[0])
        finally:
            for ref in pending:  # stopped early (an error, Ctrl-C): do not leave work running
                try:
                    ray.cancel(ref, force=True)
                except Exception:
                    pass


def _indexed(fn: Job, context: Any, index: int, task: Task) -> tuple[int, Any]:
    return index, fn(context, task)


EXECUTORS = ("local", "ray")


def make_executor(name: str, jobs: int = 1, address: str | None = None) -> Executor:
    """The executor called ``name`` ("local" or "ray") with ``jobs`` workers (Ray: or the cluster at ``address``)."""
    if name == "local":
        if address:
            raise AsqError("a Ray cluster's address needs the ray executor (--executor ray)")
        return LocalProcesses(jobs)
    if name == "ray":
        return Ray(jobs, address)
    raise AsqError(f"unknown executor {name!r}; choose {' or '.join(EXECUTORS)}")
