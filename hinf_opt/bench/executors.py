"""Where a sweep's runs execute: forked local worker processes (killed with their process groups
when the sweep stops) or a Dask cluster (its scheduler probed first)."""

from __future__ import annotations

import os
import signal
import time

from .. import interrupts
from . import tasks  # its run_task looked up at each call (tests replace it)
from .tasks import BenchRunError

__all__ = ["run_local", "run_dask", "probe_scheduler"]


# ---- local worker processes ---------------------------------------------------------------------
def _init_worker(parent_pid: int):
    """A forked worker: SIGINT is the parent's business (it ends the workers), SIGTERM ends a
    worker at once; it dies with its parent (``PR_SET_PDEATHSIG`` with SIGKILL, Linux), even a
    parent killed with SIGKILL; it leads a process group of its own (what it starts, e.g. a
    compiler, is killed with it); it holds none of the parent's locks."""
    from ..solvers.multistart import init_worker

    init_worker(parent_pid, signal.SIGKILL, own_group=True)


def _kill_workers(children) -> None:
    """SIGKILL every worker (``children``: `interrupts.NewChildren` made just before the
    executor) and its process group; reap them."""
    procs = children.processes()
    for proc in procs:
        pid = proc.pid
        if pid is None:
            continue
        for kill in (lambda: os.killpg(pid, signal.SIGKILL), lambda: os.kill(pid, signal.SIGKILL)):
            try:
                kill()
            except OSError:
                pass
    for proc in procs:
        try:
            proc.join(10)
        except Exception:  # noqa: BLE001 - already reaped by the executor
            pass


def run_local(todo, done, workers):
    if workers <= 1:
        for t in todo:
            done(tasks.run_task(t))
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, wait
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("fork")
    children = interrupts.NewChildren()
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(os.getpid(),))
    clean = False
    try:
        futs = {ex.submit(tasks.run_task, t): i for i, t in enumerate(todo)}
        pending = set(futs)
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in sorted(finished, key=futs.get):
                try:
                    rec = f.result()
                except BrokenProcessPool as exc:
                    raise BenchRunError(f"a worker process died ({exc}); the finished runs are "
                                        "saved: run the same command again to continue") \
                        from None
                done(rec)  # an append that fails ends the sweep now, not after every run
        clean = True
    finally:
        if not clean:  # an error, a failed append, SIGINT/SIGTERM: end the workers now
            _kill_workers(children)
        ex.shutdown(wait=True, cancel_futures=True)


# ---- Dask ---------------------------------------------------------------------------------------
def probe_scheduler(address: str, timeout: float = 10.0) -> None:
    """Connect to a Dask scheduler's address and read its handshake within ``timeout``
    seconds, reading at most a few kB: a `BenchRunError` says what is wrong (nothing listens,
    a server that never answers, an HTTP server, a reply that is not Dask's)."""
    import socket
    import struct
    from urllib.parse import urlsplit

    u = urlsplit(address if "://" in address else "tcp://" + address)
    if u.scheme not in ("tcp", "tls"):
        raise BenchRunError(f"--scheduler {address}: expected 'local' or tcp://HOST:PORT")
    if u.scheme == "tls":
        return  # TLS: distributed's own (bounded) connect; nothing to probe in clear
    try:
        host, port = u.hostname, u.port or 8786
    except ValueError:
        raise BenchRunError(f"--scheduler {address}: not a valid address (tcp://HOST:PORT)") \
            from None
    if not host:
        raise BenchRunError(f"--scheduler {address}: no host (expected tcp://HOST:PORT)")
    deadline = time.monotonic() + timeout
    try:
        sock = socket.create_connection((host, port), timeout=timeout)
    except OSError as exc:
        raise BenchRunError(f"--scheduler {address}: cannot connect "
                            f"({exc.strerror or exc}); is a Dask scheduler running there?") \
            from None

    def read(n):
        buf = b""
        while len(buf) < n:
            left = deadline - time.monotonic()
            if left <= 0:
                raise socket.timeout()
            sock.settimeout(left)
            b = sock.recv(n - len(buf))
            if not b:
                raise ConnectionError("the server closed the connection")
            buf += b
        return buf

    try:
        (size,) = struct.unpack("<Q", read(8))
        if size > 1 << 16:
            raise BenchRunError(f"--scheduler {address}: the server's first message claims "
                                f"{size} bytes; that is no Dask handshake (not a Dask "
                                "scheduler)")
        body = read(size)
    except socket.timeout:
        raise BenchRunError(f"--scheduler {address}: connected, but no Dask handshake came "
                            f"within {timeout:g} s (an HTTP server, or something else that "
                            "is not a Dask scheduler, listens there)") from None
    except (ConnectionError, OSError) as exc:
        raise BenchRunError(f"--scheduler {address}: the connection ended during the handshake "
                            f"({exc}); not a Dask scheduler?") from None
    finally:
        sock.close()
    if b"compression" not in body and b"pickle-protocol" not in body:
        raise BenchRunError(f"--scheduler {address}: the server's reply is not a Dask "
                            "handshake (not a Dask scheduler)")


def run_dask(todo, done, scheduler, *, idle_timeout=120.0, connect_timeout=10.0, say=None):
    try:
        from distributed import Client, as_completed
        from distributed.client import FutureCancelledError
    except ImportError as exc:  # pragma: no cover - the optional extra
        raise ImportError("the Dask scheduler needs the optional extra: "
                          "pip install 'hinf-opt[dask]'") from exc
    try:
        from distributed import KilledWorker
    except ImportError:  # pragma: no cover - older distributed
        from distributed.scheduler import KilledWorker
    own = not isinstance(scheduler, Client)
    if own:
        probe_scheduler(scheduler, connect_timeout)
        try:
            client = Client(scheduler, timeout=connect_timeout, set_as_default=False)
        except (OSError, TimeoutError) as exc:
            raise BenchRunError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    else:
        client = scheduler
    futs = []
    try:
        futs = [client.submit(tasks.run_task, t, key=f"bench-{i}-{t['problem']}-{t['solver']}-"
                                              f"{t['seed']}-{t['budget']}", pure=False)
                for i, t in enumerate(todo)]
        index = {f.key: i for i, f in enumerate(futs)}
        ac = as_completed(futs, loop=client.loop)  # not default_client(): the CLI sets none
        left = len(futs)
        idle_since = None
        while left:
            batch = ac.next_batch(block=False)
            if not batch:
                try:
                    n = len(client.scheduler_info(n_workers=-1).get("workers", {})) \
                        if hasattr(client, "scheduler_info") else 1
                except TypeError:  # older distributed: no n_workers argument
                    n = len(client.scheduler_info().get("workers", {}))
                except Exception as exc:  # noqa: BLE001 - the scheduler went away
                    raise BenchRunError(f"lost the Dask scheduler ({type(exc).__name__}: "
                                        f"{exc}); the finished runs are saved: run the same "
                                        "command again to continue") from None
                if n == 0:
                    idle_since = idle_since or time.monotonic()
                    if time.monotonic() - idle_since > idle_timeout:
                        raise BenchRunError(
                            f"the Dask cluster has had no worker for {idle_timeout:g} s "
                            f"({left} runs not done); the finished runs are saved: start "
                            "workers and run the same command again to continue")
                else:
                    idle_since = None
                time.sleep(0.2)
                continue
            for f in sorted(batch, key=lambda f: index.get(f.key, 0)):
                left -= 1
                try:
                    rec = f.result()
                except KilledWorker as exc:  # the run killed its worker(s): a failed run
                    t = todo[index[f.key]]
                    rec = tasks.nonfinite_to_none({"problem": t["problem"], "family": t["family"],
                                   "solver": t["solver"], "seed": int(t["seed"]),
                                   "n_params": None,
                                   **tasks.error_fields(t, RuntimeError(
                                       f"its Dask worker died while running it ({exc})"),
                                       time.perf_counter()),
                                   "data_sha256": t.get("data_sha256")})
                except (FutureCancelledError, OSError) as exc:
                    raise BenchRunError(f"lost the Dask scheduler ({type(exc).__name__}: "
                                        f"{exc}); the finished runs are saved: run the same "
                                        "command again to continue") from None
                done(rec)
    finally:
        try:
            if futs:
                client.cancel(futs)
        except Exception:  # noqa: BLE001 - the scheduler may be gone
            pass
        if own:
            try:
                client.close(timeout=connect_timeout)
            except Exception:  # noqa: BLE001
                pass
