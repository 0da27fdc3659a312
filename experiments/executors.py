"""Where a sweep's tasks run: in this process, a local process pool, or a Dask cluster.

Every back end has the same small interface (:class:`Executor`): ``submit(fn, *args,
priority=0, **kwargs)`` returns a future, ``wait_any(pending)`` blocks until some futures
of ``pending`` are done and returns them, ``close()`` stops the workers. Tasks are
top-level functions, so every back end runs the same code and gives the same numbers.

Worker deaths (``os._exit``, a crash in native code, the out-of-memory killer): the local
pool survives them (:class:`LocalExecutor`: the innocent tasks are run again, a task that
kills its worker twice fails with :class:`WorkerDied`); Dask reschedules the tasks of a
lost worker itself and fails one that kills workers repeatedly (``KilledWorker``). In this
process (``workers=0``) a death ends the sweep.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import itertools
import logging
import multiprocessing
import os
import shutil
import signal
import tempfile
from collections.abc import Callable
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any, Protocol

log = logging.getLogger("clutch_ilc")

DASK_CONNECT_TIMEOUT_S = 5.0
"""How long to try to reach a Dask scheduler before giving up, s."""

NO_DASK = "--scheduler needs Dask: pip install clutch-ilc[dask]"
"""The error when a Dask scheduler is asked for and ``dask.distributed`` is missing."""

MAX_BARREN_BREAKS = 3
"""Pool breaks in a row with no task running before the local pool gives up."""


class WorkerDied(RuntimeError):
    """The worker process running a task died (``os._exit``, a signal, out of memory)."""


class Executor(Protocol):
    """What :func:`experiments.sweep.run_sweep` needs of a back end."""

    def submit(self, fn: Callable[..., Any], *args: Any, priority: int = 0,
               **kwargs: Any) -> Any:
        """Start ``fn(*args, **kwargs)``; a future (``done()``, ``result()``)."""

    def wait_any(self, pending: set) -> set:
        """Block until at least one future of ``pending`` is done; the done ones."""

    def close(self) -> None:
        """Stop the workers (and a cluster this executor started)."""


# --------------------------------------------------------------------------------------
# in this process
# --------------------------------------------------------------------------------------
class SerialExecutor:
    """Runs every task at submission, in this process (``workers=0``, for debugging)."""

    def submit(self, fn: Callable[..., Any], *args: Any, priority: int = 0,
               **kwargs: Any) -> cf.Future:
        """Run ``fn`` now; a finished future with its result or exception.

        ``SystemExit`` is kept in the future like any exception (a task must not end the
        sweep); ``KeyboardInterrupt`` propagates.
        """
        f: cf.Future = cf.Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except (Exception, SystemExit) as exc:
            f.set_exception(exc)
        return f

    def wait_any(self, pending: set) -> set:
        """The done futures of ``pending`` (all of them: tasks run at submission)."""
        return {f for f in pending if f.done()}

    def close(self) -> None:
        """Nothing to stop."""


# --------------------------------------------------------------------------------------
# a local process pool that survives its workers' deaths
# --------------------------------------------------------------------------------------
def _tracked(marker: str, fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Run ``fn`` in a pool worker with ``marker`` on disk meanwhile: a death leaves it."""
    with open(marker, "w") as fh:
        fh.write(str(os.getpid()))
    try:
        return fn(*args, **kwargs)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(marker)


@dataclass(eq=False)
class _Task:
    seq: int
    fn: Callable[..., Any]
    args: tuple
    kwargs: dict
    proxy: cf.Future
    pool: Any = None
    inner: cf.Future | None = None


def _death(exitcode: int | None) -> str:
    """How a process ended, in words: ``exit code 3``, ``SIGSEGV, signal 11``."""
    if exitcode is None:
        return "exit status unknown"
    if exitcode < 0:
        try:
            return f"{signal.Signals(-exitcode).name}, signal {-exitcode}"
        except ValueError:
            return f"signal {-exitcode}"
    return f"exit code {exitcode}"


def _ignore_sigint() -> None:
    """A pool worker's start: Ctrl-C is the sweep's to handle. A terminal sends SIGINT to
    the whole process group; the main process stops the sweep (a campaign's checkpoint
    lets it continue when the sweep is run again) and each worker finishes its task."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalExecutor:
    """A ``ProcessPoolExecutor`` of ``workers`` processes (spawn: fresh interpreters, as on
    a cluster) that survives the death of a worker.

    A dead worker breaks the whole pool: every pending future gets ``BrokenProcessPool``.
    The futures this executor returns are its own, so it can run their tasks again: each
    task leaves a marker file while it runs, so after a break the tasks that were running
    (the suspects) are known. The others go to a fresh pool as if nothing had happened;
    each suspect runs again alone, in a pool of one beside the main pool. A suspect that
    kills that worker too fails with :class:`WorkerDied` naming the exit code or signal;
    the innocent one finishes normally. After :data:`MAX_BARREN_BREAKS` breaks in a row
    with no task running (workers that cannot start), the tasks fail with
    :class:`WorkerDied` instead of being retried for ever.
    """

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self._ctx = multiprocessing.get_context("spawn")
        self._dir = tempfile.mkdtemp(prefix="clutch-ilc-tasks-")
        self._seq = itertools.count()
        self._live: dict[cf.Future, _Task] = {}
        self._quarantine: list[_Task] = []
        self._solo: cf.ProcessPoolExecutor | None = None
        self._solo_task: _Task | None = None
        self._barren = 0
        self.restarts = 0
        """Pools replaced after a worker's death (for tests and logs)."""
        self.pool = self._new_pool(workers)

    def _new_pool(self, n: int) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(max_workers=n, mp_context=self._ctx,
                                      initializer=_ignore_sigint)

    def _marker(self, task: _Task) -> str:
        return os.path.join(self._dir, f"{task.seq}.running")

    def submit(self, fn: Callable[..., Any], *args: Any, priority: int = 0,
               **kwargs: Any) -> cf.Future:
        """Queue ``fn(*args, **kwargs)`` on the pool (``priority`` is ignored)."""
        task = _Task(next(self._seq), fn, args, kwargs, cf.Future())
        self._start(task, self.pool)
        return task.proxy

    def _start(self, task: _Task, pool: cf.ProcessPoolExecutor) -> None:
        task.pool = pool
        try:
            task.inner = pool.submit(_tracked, self._marker(task), task.fn, *task.args,
                                     **task.kwargs)
        except BrokenProcessPool as exc:  # broke before we noticed: recovered in wait_any
            task.inner = cf.Future()
            task.inner.set_exception(exc)
        self._live[task.inner] = task

    def wait_any(self, pending: set) -> set:
        """Block until a future of ``pending`` is done (recovering from broken pools on
        the way); the done ones."""
        pending = set(pending)
        while True:
            done = {p for p in pending if p.done()}
            if done or not self._live:
                return done
            finished = cf.wait(list(self._live), return_when=cf.FIRST_COMPLETED).done
            broken = []
            for f in finished:
                task = self._live.pop(f)
                if isinstance(f.exception(), BrokenProcessPool):
                    broken.append(task)
                else:
                    self._resolve(task)
            for pool in dict.fromkeys(t.pool for t in broken):
                self._recover(pool, [t for t in broken if t.pool is pool])
            self._next_solo()

    def _resolve(self, task: _Task) -> None:
        if task is self._solo_task:
            self._solo_task = None
        if task.inner.cancelled():
            task.proxy.cancel()
            return
        exc = task.inner.exception()
        if exc is None:
            task.proxy.set_result(task.inner.result())
            self._barren = 0
        else:
            task.proxy.set_exception(exc)

    def _fail(self, task: _Task, message: str) -> None:
        task.proxy.set_exception(WorkerDied(message))
        if task is self._solo_task:
            self._solo_task = None

    def _recover(self, pool: cf.ProcessPoolExecutor, victims: list[_Task]) -> None:
        """Sort out the tasks of a broken pool: done, innocent (again) or suspect (alone)."""
        processes = dict(getattr(pool, "_processes", None) or {})
        pool.shutdown(wait=True)  # every future of the pool is settled, its workers gone
        solo = pool is self._solo
        if solo:
            self._solo, self._solo_task = None, None
        for f, task in list(self._live.items()):
            if task.pool is pool:
                del self._live[f]
                if isinstance(f.exception(), BrokenProcessPool):
                    victims.append(task)
                else:
                    self._resolve(task)
        victims.sort(key=lambda t: t.seq)
        running = {t for t in victims if os.path.exists(self._marker(t))}
        for t in running:
            with contextlib.suppress(OSError):
                os.unlink(self._marker(t))
        self.restarts += 1
        if running:
            self._barren = 0
        else:
            self._barren += 1
            if self._barren >= MAX_BARREN_BREAKS:
                for t in victims:
                    self._fail(t, f"the process pool broke {self._barren} times in a row "
                                  "with no task running (workers cannot start?)")
                if not solo:
                    self.pool = self._new_pool(self.workers)
                return
        if solo:  # one task ran there: it killed its worker a second time
            codes = [p.exitcode for p in processes.values()]
            how = _death(codes[0] if len(codes) == 1 else None)
            for t in victims:
                if t not in running:  # the worker died before the task started
                    self._quarantine.insert(0, t)
                    continue
                log.warning("%s killed its worker again, alone (%s): giving up on it",
                            getattr(t.fn, "__name__", "a task"), how)
                self._fail(t, f"the worker process died twice while running this task, the "
                              f"second time alone ({how}): a crash in native code, os._exit "
                              f"or the out-of-memory killer")
            return
        self.pool = self._new_pool(self.workers)
        log.warning("a worker process died; %d task(s) that were running will run again "
                    "alone, %d go to a fresh pool", len(running), len(victims) - len(running))
        for t in victims:
            if t in running:
                self._quarantine.append(t)
            else:
                self._start(t, self.pool)

    def _next_solo(self) -> None:
        """Start the next suspect in the pool of one, or close that pool when none is left."""
        if self._solo_task is not None:
            return
        if not self._quarantine:
            if self._solo is not None:
                self._solo.shutdown(wait=False)
                self._solo = None
            return
        if self._solo is None:
            self._solo = self._new_pool(1)
        self._solo_task = self._quarantine.pop(0)
        self._start(self._solo_task, self._solo)

    def close(self) -> None:
        """Cancel the queued tasks, wait for the running ones, stop the processes."""
        for pool in (self.pool, self._solo):
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
        for task in [*self._live.values(), *self._quarantine]:
            task.proxy.cancel()
        self._live.clear()
        self._quarantine.clear()
        shutil.rmtree(self._dir, ignore_errors=True)


# --------------------------------------------------------------------------------------
# Dask
# --------------------------------------------------------------------------------------
def _connect(client_type: Any, address: Any, timeout_s: float) -> Any:
    """``client_type(address, timeout=timeout_s)``, given up ``timeout_s`` + 5 s on.

    Dask's own timeout covers the connection, not the handshake: a port that accepts the
    connection and answers something else (the dashboard's 8787 for the scheduler's 8786)
    held it for ever. The client is made in a daemon thread, left behind on a timeout.
    """
    import threading

    box: dict[str, Any] = {}

    def make() -> None:
        try:
            box["client"] = client_type(address, timeout=timeout_s)
        except Exception as exc:  # noqa: BLE001 - handed to the caller
            box["error"] = exc

    thread = threading.Thread(target=make, name="dask-connect", daemon=True)
    thread.start()
    thread.join(timeout_s + 5.0)
    if "error" in box:
        raise box["error"]
    if "client" not in box:
        raise TimeoutError("it accepted the connection but gave no Dask handshake (a "
                           "dashboard or another service on that port?)")
    return box["client"]


class DaskExecutor:
    """A ``dask.distributed.Client`` on ``address`` (``"local"``: a new LocalCluster of
    ``workers`` processes).

    Raises
    ------
    ValueError
        When Dask is not installed, or the scheduler cannot be reached within
        ``timeout_s`` (the message names the address).
    """

    def __init__(self, address: Any, workers: int, *,
                 timeout_s: float = DASK_CONNECT_TIMEOUT_S) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise ValueError(NO_DASK) from None

        self.cluster = None
        if address == "local":
            self.cluster = LocalCluster(n_workers=max(workers, 1), threads_per_worker=1,
                                        processes=True)
            address = self.cluster
        try:
            self.client = _connect(Client, address, timeout_s)
        except Exception as exc:
            if self.cluster is not None:
                self.cluster.close()
            first = (str(exc).strip().splitlines() or [""])[0]
            raise ValueError(f"cannot reach the Dask scheduler at {address} within "
                             f"{timeout_s:g} s ({type(exc).__name__}: {first})") from None

    def submit(self, fn: Callable[..., Any], *args: Any, priority: int = 0, **kwargs: Any):
        """Submit ``fn(*args, **kwargs)`` (impure: never deduplicated) with ``priority``."""
        return self.client.submit(fn, *args, pure=False, priority=priority, **kwargs)

    def wait_any(self, pending: set) -> set:
        """Block until a future of ``pending`` is done; the done ones."""
        from dask.distributed import wait

        return set(wait(list(pending), return_when="FIRST_COMPLETED").done)

    def close(self) -> None:
        """Close the client, and the LocalCluster if this executor started it."""
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(workers: int, scheduler: Any = None) -> Executor:
    """The back end of a sweep.

    Parameters
    ----------
    workers : int
        Local worker processes; 0 runs everything in this process. With
        ``scheduler="local"``, the LocalCluster's workers.
    scheduler : str or cluster, optional
        A Dask scheduler address (``tcp://host:8786``), ``"local"``, or a cluster object;
        None for the local back ends.

    Raises
    ------
    ValueError
        From :class:`DaskExecutor`: no Dask, or an unreachable scheduler.
    """
    if scheduler is not None:
        return DaskExecutor(scheduler, workers)
    if workers == 0:
        return SerialExecutor()
    return LocalExecutor(workers)
