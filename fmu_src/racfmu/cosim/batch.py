"""One engine for every batch of co-simulations: dask.distributed.

``racfmu reproduce`` (:func:`racfmu.study.reproduce.run_study`) and ``racfmu campaign``
(:func:`racfmu.campaign.runner.run_campaign`) both submit their runs through
:func:`run_batch` on the client of :func:`batch_client`:

- without a scheduler address, a LocalCluster of ``workers`` processes (one thread each,
  born with SIGINT ignored: the driver alone stops a batch, from the first instant); with
  one, an existing cluster, reached within :data:`CONNECT_TIMEOUT` or refused in one line;
- the runs go out through a bounded window (a few per worker thread), so the driver's memory
  does not grow with the number of runs, and each result is handed to the caller as it
  ends (in the order they finish);
- an SSP travels to the workers as bytes (no shared file system is assumed); each worker
  extracts it once (:func:`worker_session`) and keeps its FMU instances between runs
  (fmi2Reset), and removes its folders when it closes (:class:`Cleanup`);
- a LocalCluster's scheduler lives in the driver's process: the runs go to it in blocks
  (:func:`run_batch`), so that dask's record of each submission and its key cache do not
  grow with the number of runs (measured by ``make soak``).
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import shutil
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from itertools import islice
from pathlib import Path
from typing import Any

from distributed.diagnostics.plugin import WorkerPlugin

from racfmu.cosim.interrupt import deferred_interrupt
from racfmu.errors import ClusterLost, RacfmuError

logger = logging.getLogger(__name__)

#: Seconds within which a scheduler at ``--scheduler`` must answer as dask does.
CONNECT_TIMEOUT = 10.0
#: Runs in flight per worker thread (the submission window; it goes out half at a time).
WINDOW_PER_WORKER = 8
#: Runs between two clearings of dask's key cache (:func:`run_batch`).
KEY_CACHE_EVERY = 10_000
#: glibc's trim threshold, which dask's nanny sets to 64 KiB in its workers
#: (``distributed.nanny.pre-spawn-environ``): setting it turns off glibc's dynamic mmap
#: threshold, so every array above 128 KiB (a run's record, 10 MB; each temporary of its
#: metrics) is a fresh mmap, page-faulted in and unmapped again. Measured: a campaign
#: case's metrics 0.012 s in-process, 0.033 s with it (``make bench``). Our workers run with
#: glibc's default unless the user's environment sets it.
MALLOC_TRIM = "MALLOC_TRIM_THRESHOLD_"
_TRIM_AT_START = os.environ.get(MALLOC_TRIM)  # (the user's; dask's nanny writes os.environ)


class BatchError(RacfmuError):
    """No cluster to run a batch on (a bad or silent scheduler address)."""


# ---------------------------------------------------------------- on a worker
#: The worker's sessions per (SSP, loop) digest: extracted once, instances kept between runs.
_SESSIONS: dict[str, tuple[Any, Path]] = {}


class Cleanup(WorkerPlugin):
    """A dask worker plugin: when the worker closes, its sessions are closed and their
    folders removed (a worker killed with SIGKILL cannot run it).
    """

    name = "racfmu-batch-cleanup"

    def teardown(self, worker: Any) -> None:
        """Close the worker's co-simulation sessions (their FMU instances and folders)."""
        close_sessions()


def close_sessions() -> None:
    """Close this process's batch sessions and remove their folders."""
    while _SESSIONS:
        _, (s, d) = _SESSIONS.popitem()
        try:
            s.close()
        finally:
            shutil.rmtree(d, ignore_errors=True)


def worker_session(ssp_bytes: bytes, loop_bytes: bytes | None) -> tuple[Any, float]:
    """The session of this process for the SSP ``ssp_bytes``, and the start-up time it cost
    now (0 when it existed).

    Parameters
    ----------
    ssp_bytes : bytes
        The SSP archive.
    loop_bytes : bytes, optional
        The C loop (racloop.so): the session is a :class:`racfmu.cosim.cloop.CSession`;
        None: our Python master (:class:`racfmu.cosim.master.Session`).
    """
    from racfmu.cosim.cloop import CSession
    from racfmu.cosim.master import Session

    key = hashlib.sha256(ssp_bytes + (loop_bytes or b"")).hexdigest()
    if key in _SESSIONS:
        return _SESSIONS[key][0], 0.0
    t0 = time.perf_counter()
    d = Path(tempfile.mkdtemp(prefix="racfmu_batch_worker_"))
    path = d / "ClosedLoop.ssp"
    path.write_bytes(ssp_bytes)
    try:
        if loop_bytes is not None:
            lib = d / "racloop.so"
            lib.write_bytes(loop_bytes)
            s: Any = CSession(path, lib)
        else:
            s = Session(path)
    except BaseException:
        shutil.rmtree(d, ignore_errors=True)
        raise
    _SESSIONS[key] = (s, d)
    return s, time.perf_counter() - t0


# ---------------------------------------------------------------- the driver
def check_workers(workers: int | None, scheduler: str | None = None) -> int:
    """The workers of a LocalCluster: ``workers``, default one per core.

    Raises
    ------
    BatchError
        ``workers`` outside 1 to the cores of this machine (without ``scheduler``: more
        need a cluster).
    """
    cores = os.cpu_count() or 1
    if workers is None:
        return cores
    if not 1 <= workers <= cores and scheduler is None:
        raise BatchError(f"--workers: expected 1 to {cores} (the cores of this machine; "
                         f"more need a cluster: --scheduler), got {workers}")
    return workers


_ADDRESS = re.compile(r"^(?:(?P<scheme>[a-z]+)://)?(?P<host>\[[0-9a-fA-F:]+\]|[^\s/:\[\]]+)"
                      r":(?P<port>\d{1,5})$")


def connect(address: str, timeout: float = CONNECT_TIMEOUT) -> Any:
    """A dask Client of the scheduler at ``address`` (``tcp://host:port``), or one line.

    The address is parsed first; a TCP port that refuses is said at once; a port that
    answers but not as a dask scheduler (another server, nothing) is given up after
    ``timeout`` s.

    Raises
    ------
    BatchError
        Naming the address and what happened.
    """
    from dask.distributed import Client

    m = _ADDRESS.match(address.strip())
    if m is None or not 0 < int(m["port"]) < 65536 or (m["scheme"] or "tcp") not in (
            "tcp", "tls"):
        raise BatchError(f"--scheduler: expected an address tcp://HOST:PORT (or tls://), "
                         f"got {address!r}")
    host, port = m["host"].strip("[]"), int(m["port"])
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as exc:
        raise BatchError(f"--scheduler {address}: no dask scheduler there "
                         f"({exc.strerror or exc})") from None
    box: dict[str, Any] = {}

    def attempt() -> None:  # (a thread: dask's handshake with a foreign server can hang)
        try:
            box["client"] = Client(address, timeout=timeout)
        except BaseException as exc:  # noqa: BLE001 - reported below, in one line
            box["error"] = exc

    th = threading.Thread(target=attempt, name="racfmu-connect", daemon=True)
    th.start()
    th.join(timeout + 5.0)
    if "client" in box:
        return box["client"]
    why = box.get("error")
    detail = f"{type(why).__name__}: {' '.join(str(why).split())[:200]}" if why is not None \
        else f"no answer within {timeout:g} s"
    raise BatchError(f"--scheduler {address}: no dask scheduler there ({detail})")


def _quiet_dask() -> None:
    """Dask's own messages only with --verbose: the workers' warnings and errors reach the
    terminal, the driver's client and event loop say nothing below CRITICAL (what they
    would log, a lost scheduler or an interrupted wait with its tracebacks, ends the batch
    in one line of ours: ClusterLost, or the interrupted line).
    """
    if logger.isEnabledFor(logging.INFO):
        return
    import dask

    dask.config.set({"logging.distributed": "warning"})
    for name in [n for n in logging.root.manager.loggerDict if n.startswith("distributed")]:
        logging.getLogger(name).setLevel(logging.CRITICAL)
    # (and the event loop's: a Ctrl-C while dask's sync() waits makes tornado log the
    # traceback of dask's own cancel callback, a NameError in distributed.utils)
    for name in ("distributed", "tornado", "tornado.application", "asyncio"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


#: The launcher of the worker processes, once per driver process (see :func:`_worker_launcher`).
_LAUNCHER: list[Path] = []


def _worker_launcher() -> Path:
    """An executable that starts this Python with SIGINT ignored, for multiprocessing's
    spawn method (the one dask starts its worker processes with).

    A terminal's Ctrl-C goes to the whole process group: the workers must ignore it, so
    that the driver alone stops a batch, with one line and no worker traceback. An ignored
    signal stays ignored across exec, and Python leaves a signal ignored at start-up as it
    found it, so the workers are born ignoring SIGINT, whenever the nanny starts (or
    restarts) them (spawn is dask's default method of starting them; the launcher serves
    every spawn of this process). The driver itself never ignores it: a Ctrl-C while the
    cluster starts stops the command once it is up (:func:`deferred_interrupt`). The
    launcher is a two-line shell script in a private temporary folder, removed when the
    driver exits.
    """
    if _LAUNCHER and _LAUNCHER[0].is_file():
        return _LAUNCHER[0]
    import atexit
    import shlex
    import sys

    folder = Path(tempfile.mkdtemp(prefix="racfmu-worker-"))
    exe = folder / "python"
    exe.write_text("#!/bin/sh\n# racfmu: a dask worker that ignores a terminal's Ctrl-C\n"
                   f"trap '' INT\nexec {shlex.quote(sys.executable)} \"$@\"\n")
    exe.chmod(0o700)
    atexit.register(shutil.rmtree, folder, True)
    _LAUNCHER[:] = [exe]
    return exe


def local_cluster(workers: int, scratch: Path | None = None) -> Any:
    """A LocalCluster of ``workers`` processes that ignore SIGINT (:func:`_worker_launcher`):
    a terminal's Ctrl-C goes to the whole process group, and the driver alone stops the
    batch (one line, no worker tracebacks), from the first instant, the cluster's start
    included. With ``scratch``, the workers' temporary folder (``TMPDIR``) is that folder:
    what they leave there (a worker killed on a slow retirement runs no teardown) the driver
    removes with it. The workers keep glibc's own malloc settings (:data:`MALLOC_TRIM`).
    """
    import multiprocessing.spawn

    import dask
    from dask.distributed import LocalCluster

    if os.name == "posix":
        multiprocessing.spawn.set_executable(str(_worker_launcher()))
    # the worker processes configure their logging when they import distributed, from the
    # environment they inherit: INFO lines of theirs only with --verbose
    env_key = "DASK_LOGGING__DISTRIBUTED"
    saved = {k: os.environ.get(k) for k in (env_key, "TMPDIR", MALLOC_TRIM)}
    if not logger.isEnabledFor(logging.INFO):
        os.environ[env_key] = "warning"
    if scratch is not None:
        os.environ["TMPDIR"] = str(scratch)
    if _TRIM_AT_START is None:  # (an earlier cluster's nanny left dask's value here)
        os.environ.pop(MALLOC_TRIM, None)
    trim = {f"distributed.nanny.pre-spawn-environ.{MALLOC_TRIM}": _TRIM_AT_START}
    try:
        with deferred_interrupt() as got, dask.config.set(trim):
            # (no dashboard; the scheduler's own HTTP routes on a free port: on its default,
            # 8787, another dask on the machine made it warn on the user's terminal)
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=logging.WARNING,
                                   scheduler_kwargs={"dashboard_address": ":0"})
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    if got:  # (Ctrl-C or SIGTERM while it started: honoured now that it can close cleanly)
        cluster.close()
        raise KeyboardInterrupt
    return cluster


@contextmanager
def batch_client(workers: int, scheduler: str | None = None) -> Iterator[Any]:
    """A dask Client for a batch: of the scheduler at ``scheduler``, or of a LocalCluster
    of ``workers`` processes that closes with it (scheduler and workers down together).

    Raises
    ------
    BatchError
        No dask scheduler at ``scheduler`` (:func:`connect`).
    """
    from dask.distributed import Client

    _quiet_dask()
    cluster = client = scratch = None
    finished = False
    try:
        if scheduler:
            client = connect(scheduler)
        else:
            scratch = Path(tempfile.mkdtemp(prefix="racfmu_batch_"))
            cluster = local_cluster(workers, scratch)
            client = Client(cluster)
        client.register_plugin(Cleanup(), name=Cleanup.name)
        try:
            yield client
        except BaseException:
            if cluster is not None:  # (Ctrl-C: the runs in flight are cancelled on
                with deferred_interrupt():  # purpose; their workers need not say so)
                    _silence_workers(client)
            raise
        finished = True
    finally:
        # the teardown is not interrupted halfway (that leaves a cluster dask's exit hook
        # cannot close: a hang and a traceback); a signal meanwhile is honoured after it
        with deferred_interrupt() as got:
            if client is not None and cluster is not None and finished:
                # (a worker that heartbeats while it is retired warns "Scheduler was
                # unaware of this worker" on the user's terminal: seen once in 10^5 cases)
                _silence_workers(client)
                client.retire_workers(close_workers=True)
            if client is not None:
                client.close()
            if cluster is not None:
                cluster.close()
            if scratch is not None:  # (the workers' folders, also of one killed on close)
                shutil.rmtree(scratch, ignore_errors=True)
    if got:
        raise KeyboardInterrupt


def _quiet_worker() -> None:
    """On a worker: its distributed loggers at ERROR only."""
    for name in ("distributed", "distributed.worker", "distributed.worker.state_machine",
                 "distributed.core", "distributed.nanny"):
        logging.getLogger(name).setLevel(logging.ERROR)


def _silence_workers(client: Any) -> None:
    """Before a local cluster is torn down early: its workers' warnings about the runs
    that are cancelled are not news (best effort, a few seconds at most).
    """
    try:
        client.run(_quiet_worker, nanny=False)
        client.run(_quiet_worker, nanny=True)
    except Exception:  # noqa: BLE001, S110 - the cluster goes down anyway
        pass


def run_batch(client: Any, fn: Callable[..., Any], items: Iterable[tuple[str, tuple[Any, ...]]],
              on_result: Callable[[Any], None],
              window_per_worker: int = WINDOW_PER_WORKER) -> int:
    """Run ``fn(*args)`` for each ``(key, args)`` of ``items`` on the cluster, at most a
    window of them in flight, calling ``on_result`` with each result as it ends.

    ``items`` is consumed lazily (a generator of a million runs costs nothing up front);
    ``args`` may hold futures of :meth:`Client.scatter`, and every ``args`` has the same
    length. ``fn`` should not raise: an exception of a run ends the batch (re-raised here),
    after the runs that ended before it were handed on. Returns the number of runs.

    The runs go out half a window at a time, each half in one :meth:`Client.map` (one
    message to the scheduler): dask's scheduler keeps a record of every submission it was
    sent in the default span (measured: 200 bytes a ``submit``), and the cache of
    :func:`dask.utils.key_split` keeps every key it saw (up to 10^5), which is emptied every
    :data:`KEY_CACHE_EVERY` runs, so that neither grows with the number of runs.
    """
    import dask.utils
    from dask.distributed import as_completed

    it = iter(items)
    threads = sum(client.nthreads().values()) or 1
    window = window_per_worker * threads + 4
    chunk = max(1, window // 2)
    pending = as_completed()

    def submit(count: int) -> None:
        nxt = list(islice(it, count))
        if nxt:
            pending.update(client.map(fn, *zip(*(args for _, args in nxt), strict=True),
                                      key=[key for key, _ in nxt], pure=False))

    from concurrent.futures import CancelledError

    from distributed.client import ClosedClientError
    from distributed.comm.core import CommClosedError
    from distributed.scheduler import KilledWorker

    n = done = 0
    try:
        submit(window)
        for fut in pending:
            result = fut.result()
            fut.release()
            n += 1
            done += 1
            if done >= chunk or pending.count() == 0:
                submit(done)
                done = 0
            if n % KEY_CACHE_EVERY == 0:
                dask.utils.key_split.cache_clear()
            on_result(result)
    except KilledWorker as exc:
        task = exc.args[0] if exc.args else "?"
        raise ClusterLost(f"the dask workers died running {task} (dask's retries spent) "
                          f"after {n} runs") from None
    except (CancelledError, CommClosedError, ClosedClientError, TimeoutError) as exc:
        raise ClusterLost(f"lost the dask scheduler ({type(exc).__name__}) after {n} runs"
                          ) from None
    return n


def run_batches(workers: int, scheduler: str | None, fn: Callable[..., Any],
                items: Iterable[tuple[str, tuple[Any, ...]]], shared: tuple[Any, ...],
                on_result: Callable[[Any], None]) -> int:
    """:func:`run_batch` of ``fn(*args, *shared)`` for each ``(key, args)`` of ``items``, on
    the client of :func:`batch_client`; ``shared`` (the SSP's bytes, the C loop's) is
    scattered to every worker once. Returns the number of runs.
    """
    with batch_client(workers, scheduler) as client:
        # (each in a list: a dict is one object, not one future per value)
        futures = tuple(client.scatter([x], broadcast=True)[0] if x is not None else None
                        for x in shared)
        return run_batch(client, fn, ((key, (*args, *futures)) for key, args in items),
                         on_result)
