"""Where parallel work runs: this machine's processes ("local") or a Ray cluster ("ray").

This module is the one place that knows the backends; the work functions
(:func:`pokeplan.explore.explore`, :func:`pokeplan.bench.run_bench`,
:func:`pokeplan.model.search`, :func:`pokeplan.pushnet.training.collect`) take a
:class:`Backend` (or a name) and ask it for two things:

``map_unordered(fn, jobs, workers)``
    ``fn(job)`` for every job, at most ``workers`` at a time, results in the order they
    finish (the bench's trials, the search's trials, Push-Net's sequences). ``fn`` is a
    module-level function: local worker processes are spawned and import it by name.

``streams()``
    a :class:`Streams` that runs long-lived generators (exploration's worker loops), each
    in a worker of its own (a process with a pipe, or a Ray actor), and hands their items
    to the caller as they come. A worker that ends without finishing is reported as
    :class:`Lost`, after every item it sent.

Ray is optional (``pip install 'pokeplan[ray]'``) and imported only when the "ray"
backend is asked for. ``address`` is the cluster to join (``ray start --head`` prints
it; "auto" finds one started on this machine); None starts a private local Ray (or uses
the one already initialised in this process).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import multiprocessing.connection as mp_connection
import os
import pickle
import queue as queue_mod
import signal
import threading
import uuid
from collections.abc import Callable, Iterable, Iterator

from .errors import InvalidArgument, InvalidArgumentType, MissingDependency

__all__ = ["BACKENDS", "Backend", "LocalBackend", "RayBackend", "Streams", "Lost", "END", "backend", "import_ray",
           "portable_ref", "one_blas_thread_per_worker"]

BACKENDS = ("local", "ray")
INSTALL_RAY = "pip install 'pokeplan[ray]'"


BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS",)  # numpy's BLAS here; MKL's variable would also set torch's


@contextlib.contextmanager
def one_blas_thread_per_worker():
    """Worker processes started inside this block get one BLAS thread each: the workers already fill
    the cores, and each worker's BLAS threads (which spin while they wait for work) would slow the
    others. With two workers on two cores, planning with physics adaptation took 1.3-1.6 times as
    long per call without it (``experiments/results/blas_threads_2.json`` against ``blas_threads_1.json``),
    with the same pushes.
    A variable the user has set is kept (``OPENBLAS_NUM_THREADS``, or ``OMP_NUM_THREADS``, which
    OpenBLAS reads after it); this process's own threads are not changed."""
    saved = {k: os.environ.get(k) for k in BLAS_THREAD_VARIABLES}
    if "OMP_NUM_THREADS" not in os.environ:
        for k in BLAS_THREAD_VARIABLES:
            os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class Lost:
    """A stream's worker ended before its generator finished (killed, crashed, its node gone)."""

    def __init__(self, message: str):
        self.message = message

    def __repr__(self):
        return f"Lost({self.message!r})"


END = object()  # a stream's generator finished


def import_ray():
    """The ``ray`` module, or MissingDependency saying how to install it."""
    try:
        import ray
    except ImportError:
        raise MissingDependency(f"the ray backend needs Ray, which is not installed: {INSTALL_RAY}") from None
    return ray


class Streams:
    """Generators running in workers; see :meth:`Backend.streams`. A context manager:
    leaving it stops every worker still running."""

    def start(self, key, gen_fn: Callable[..., Iterator], args: tuple, name: str = "") -> None:
        """Run ``gen_fn(*args)`` in a new worker; its items come from :meth:`poll` under ``key``."""
        raise NotImplementedError

    def poll(self, timeout: float = 1.0) -> list[tuple[object, object]]:
        """``(key, item)`` pairs ready now (waits up to ``timeout`` s for one): an item the
        generator yielded, :data:`END` when it finished, or a :class:`Lost`."""
        raise NotImplementedError

    @property
    def running(self) -> int:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class Backend:
    """Runs pokeplan's parallel work. ``name``: "local" or "ray"."""

    name = ""
    #: a lost stream worker may be replaced (its node may be gone; a new worker goes elsewhere)
    replaces_lost = False

    def map_unordered(self, fn: Callable, jobs: Iterable, workers: int = 2) -> Iterator:
        raise NotImplementedError

    def streams(self) -> Streams:
        raise NotImplementedError

    def parallelism(self) -> int:
        """How many CPUs the backend can use at once."""
        raise NotImplementedError

    def run_job(self, fn: Callable, args: tuple = (), gpus: int = 0):
        """``fn(*args)`` as one job, on a worker with ``gpus`` GPUs (a long training run); returns its
        result. Here: in this process (a GPU is this machine's)."""
        return fn(*args)

    def describe(self) -> dict:
        return {"backend": self.name}


# --- local: spawned processes -------------------------------------------------------------------
class LocalBackend(Backend):
    """This machine: a spawn ``multiprocessing`` pool, one process (and pipe) per stream."""

    name = "local"

    def map_unordered(self, fn, jobs, workers=2):
        jobs = list(jobs)
        if workers <= 1 or len(jobs) <= 1:
            yield from map(fn, jobs)
            return
        with one_blas_thread_per_worker():
            pool = mp.get_context("spawn").Pool(min(workers, len(jobs)))
        try:
            yield from pool.imap_unordered(fn, jobs)
            pool.close()
        finally:
            pool.terminate()
            pool.join()

    def streams(self):
        return _ProcessStreams()

    def parallelism(self):
        import os

        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _pipe_worker(gen_fn, args, conn):
    """Process entry point: send the generator's items down this worker's own pipe ``conn``.

    Each worker has a pipe of its own, so a worker killed in the middle of a
    message harms no other worker's messages, and the reader reads the end
    of the pipe when the worker ends, however it ends. A sender thread
    writes the pipe, so the work does not wait for the reader. A worker
    ends by itself when the reading process dies (a killed parent does not
    take daemon children with it): the sender finds the pipe closed.
    """
    outbox: queue_mod.Queue = queue_mod.Queue(maxsize=256)
    gone = threading.Event()

    def sender():
        while (item := outbox.get()) is not _STOP:
            try:
                conn.send(item)
            except OSError:  # BrokenPipeError and the like: the reader is gone
                gone.set()
                return

    thread = threading.Thread(target=sender, name="pokeplan-sender", daemon=True)
    thread.start()

    def send(item) -> bool:
        while not gone.is_set():
            try:
                outbox.put(item, timeout=0.5)
                return True
            except queue_mod.Full:
                pass
        return False

    try:
        for item in gen_fn(*args):
            if not send(item):
                return
        send(_DONE)
    except KeyboardInterrupt:
        pass
    finally:
        if not gone.is_set():
            send(_STOP)
            thread.join()
        conn.close()


_STOP = "pokeplan-stop"  # sender thread: nothing more to send
_DONE = "pokeplan-generator-done"  # on the pipe: the generator finished


def _how_it_ended(pr) -> str:
    code = pr.exitcode
    if code is not None and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"process {pr.pid} was killed by {name} before it finished"
    return f"process {pr.pid} exited (code {code}) before it finished"


class _ProcessStreams(Streams):
    def __init__(self):
        self._ctx = mp.get_context("spawn")
        self._conns, self._procs = {}, {}

    def start(self, key, gen_fn, args, name=""):
        r, w = self._ctx.Pipe(duplex=False)
        pr = self._ctx.Process(target=_pipe_worker, args=(gen_fn, args, w), daemon=True)
        try:
            with one_blas_thread_per_worker():
                pr.start()
        finally:
            w.close()  # the worker holds the only write end: its death closes the pipe
        self._conns[r] = key
        self._procs[key] = pr

    @property
    def running(self):
        return len(self._conns)

    def poll(self, timeout=1.0):
        out = []
        for r in mp_connection.wait(list(self._conns), timeout=timeout):
            key = self._conns[r]
            try:
                item = r.recv()
            except (EOFError, OSError, pickle.UnpicklingError):  # the pipe ended (or a message was cut)
                self._drop(r)
                self._procs[key].join(timeout=5)
                out.append((key, Lost(_how_it_ended(self._procs[key]))))
                continue
            if isinstance(item, str) and item == _DONE:
                self._drop(r)
                out.append((key, END))
            else:
                out.append((key, item))
        return out

    def _drop(self, r):
        del self._conns[r]
        r.close()

    def close(self):
        for pr in self._procs.values():
            if pr.is_alive():
                pr.terminate()
        for pr in self._procs.values():
            pr.join(timeout=5)
        for r in self._conns:
            r.close()
        self._conns.clear()


# --- ray: tasks and actors ----------------------------------------------------------------------
_ray_classes: dict = {}


def _ray_stream_actor(ray):
    """The actor class that runs one stream (created once, when Ray is first used)."""
    if "actor" not in _ray_classes:
        class StreamWorker:
            """Runs one generator; each item is yielded to the driver as soon as it exists
            (a Ray streaming generator), so a killed actor loses only the work in flight."""

            def run(self, gen_fn, args):
                yield from gen_fn(*args)

            def node_id(self) -> str:
                """The Ray node this worker runs on (answered while ``run`` runs)."""
                return ray.get_runtime_context().get_node_id()

        # two threads: ``run`` holds one for the stream's life, ``node_id`` may use the other
        _ray_classes["actor"] = ray.remote(num_cpus=1, max_restarts=0, max_concurrency=2)(StreamWorker)
    return _ray_classes["actor"]


def _ray_task(ray, fn):
    key = ("task", fn)
    if key not in _ray_classes:
        _ray_classes[key] = ray.remote(num_cpus=1, max_retries=1)(fn)
    return _ray_classes[key]


class RayBackend(Backend):
    """A Ray cluster (``address``), or a private local Ray when none is given.

    Every task and actor asks for one CPU. Work runs where Ray places it; the results
    (bench rows, trials, samples) come back to this process, which writes every file.
    """

    name = "ray"
    replaces_lost = True

    def __init__(self, address: str | None = None, num_cpus: int | None = None):
        ray = import_ray()
        self.ray = ray
        self.address = address
        if not ray.is_initialized():
            kw = {"ignore_reinit_error": True, "include_dashboard": False, "log_to_driver": False}
            if address is not None:
                kw["address"] = address
            elif num_cpus is not None:
                kw["num_cpus"] = num_cpus
            try:
                ray.init(**kw)
            except (ConnectionError, ValueError, RuntimeError) as exc:
                from .errors import PokeplanError

                where = f"the Ray cluster at {address}" if address else "a local Ray"
                raise PokeplanError(f"cannot start or join {where}: {str(exc).splitlines()[0][:200]}") from None

    def parallelism(self):
        return max(1, int(self.ray.cluster_resources().get("CPU", 1)))

    def run_job(self, fn, args=(), gpus=0):
        """``fn(*args)`` as one Ray task asking for one CPU and ``gpus`` GPUs: Ray places it on a node
        that has them (and waits until one does); the arguments and the result travel by value."""
        ray = self.ray
        if gpus and ray.cluster_resources().get("GPU", 0) < gpus:
            from .errors import PokeplanError

            raise PokeplanError(f"the job needs {gpus} GPU(s) and the Ray cluster has "
                                f"{ray.cluster_resources().get('GPU', 0):g}: join a GPU node or use --device cpu")
        task = ray.remote(num_cpus=1, num_gpus=gpus, max_retries=0)(fn)
        return ray.get(task.remote(*args))

    def describe(self):
        return {"backend": self.name, "address": self.address, "cluster_cpus": self.parallelism()}

    def map_unordered(self, fn, jobs, workers=2):
        ray = self.ray
        task = _ray_task(ray, fn)
        jobs = list(jobs)
        todo = iter(jobs)
        pending: list = []
        cap = max(1, int(workers))
        try:
            for job in todo:
                pending.append(task.remote(job))
                if len(pending) >= cap:
                    break
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                for ref in ready:
                    result = ray.get(ref)
                    nxt = next(todo, _NOTHING)
                    if nxt is not _NOTHING:
                        pending.append(task.remote(nxt))
                    yield result
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def streams(self):
        return _RayStreams(self.ray)


_NOTHING = object()


class _RayStreams(Streams):
    """One actor per stream; the actor's ``run`` is a streaming generator."""

    def __init__(self, ray):
        self.ray = ray
        self._actor_cls = _ray_stream_actor(ray)
        self._token = uuid.uuid4().hex[:8]
        self._gens: dict = {}  # ObjectRefGenerator -> key
        self._actors: dict = {}  # key -> actor handle

    def start(self, key, gen_fn, args, name=""):
        opts = {"name": f"pokeplan:{name or key}:{self._token}"}
        actor = self._actor_cls.options(**opts).remote()
        self._actors[key] = actor
        self._gens[actor.run.remote(gen_fn, args)] = key

    @property
    def running(self):
        return len(self._gens)

    def poll(self, timeout=1.0):
        ray = self.ray
        if not self._gens:
            return []
        ready, _ = ray.wait(list(self._gens), num_returns=1, timeout=timeout)
        out = []
        for gen in ready:
            key = self._gens[gen]
            while True:  # everything this stream has ready, in order
                try:
                    ref = next(gen)
                except StopIteration:
                    del self._gens[gen]
                    self._kill(key)
                    out.append((key, END))
                    break
                try:
                    out.append((key, ray.get(ref)))
                except (ray.exceptions.ActorDiedError, ray.exceptions.ActorUnavailableError,
                        ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError,
                        ray.exceptions.ObjectLostError) as exc:
                    del self._gens[gen]
                    self._kill(key)
                    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                    out.append((key, Lost(f"Ray worker died before it finished ({type(exc).__name__}: {first})")))
                    break
                more, _ = ray.wait([gen], timeout=0)
                if not more:
                    break
        return out

    def _kill(self, key):
        actor = self._actors.pop(key, None)
        if actor is not None:
            try:
                self.ray.kill(actor)
            except Exception:  # noqa: BLE001 - already gone
                pass

    def close(self):
        for key in list(self._actors):
            self._kill(key)
        self._gens.clear()


def portable_ref(ref):
    """A ``"file.py:function"`` reference (a world factory) with the file's absolute path, since
    workers may start in another folder; other references are returned as they are. On a real
    cluster the file must exist at that path on every node."""
    import os

    if isinstance(ref, str) and ":" in ref:
        target, _, attr = ref.rpartition(":")
        if target.endswith(".py") or "/" in target:
            return f"{os.path.abspath(target)}:{attr}"
    return ref


# --- the choice ---------------------------------------------------------------------------------
def backend(name: "str | Backend | None" = "local", address: str | None = None) -> Backend:
    """The backend called ``name`` ("local" or "ray"; a Backend is returned as it is).

    ``address``: the Ray cluster to join (the ray backend only). A missing Ray raises
    MissingDependency with the line that installs it.
    """
    if isinstance(name, Backend):
        if address is not None:
            raise InvalidArgument("address goes with a backend name, not a Backend")
        return name
    if name is None:
        name = "local"
    if not isinstance(name, str):
        raise InvalidArgumentType(f"backend must be 'local', 'ray' or a Backend, got {type(name).__name__}")
    if address is not None and not isinstance(address, str):
        raise InvalidArgumentType(f"address must be a string (HOST:PORT, ray://HOST:PORT or auto), got "
                                  f"{type(address).__name__}")
    if name == "local":
        if address is not None:
            raise InvalidArgument("address needs the ray backend (--backend ray)")
        return LocalBackend()
    if name == "ray":
        return RayBackend(address)
    raise InvalidArgument(f"backend must be one of {', '.join(BACKENDS)}, got {name!r:.30}")
