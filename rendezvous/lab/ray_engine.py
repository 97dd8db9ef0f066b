"""The Ray engine: sweeps and comparisons on a Ray cluster (the ``ray`` extra).

Connecting (:func:`connect`, what ``--engine ray [--address ADDR]`` does): an
``address`` (``HOST:PORT`` of the head node, as ``ray start --head`` prints it,
or a ``ray://`` Ray Client address) is joined. Without one, Ray's own order
(the ``ray.init`` documentation): the cluster named by ``RAY_ADDRESS``, else
the one the latest ``ray start`` on this machine recorded, if it answers; else
a local Ray is started with ``workers`` CPUs (no dashboard, a small object
store, workers at the driver's priority as the process pool's are: Ray's
default lowers them by 15 nice levels, which on a shared machine hands their
CPU to everyone else). ``address="local"`` always starts a local one. A process that is
already connected (it called ``ray.init`` itself) keeps its connection; a
connection this module made is closed when the executor's map ends.

Running (:meth:`RayExecutor.map_unordered`): one plain Ray task per job (one
CPU each), at most twice the cluster's CPUs in flight, collected with
``ray.wait`` as they finish, so the caller writes each result at once (a sweep
appends its row). A task whose worker process or node dies is retried by Ray
on any node (``max_retries``, default 3); past the retries the job is lost:
``on_lost(task, message)`` gives its result (a sweep writes a row with status
``error``, which a later run of the sweep runs again), else the loss is raised
(a :class:`~rendezvous.errors.RendezvousError`). An exception inside a job is
not retried and propagates as itself, as with the process pool.
KeyboardInterrupt (Ctrl-C) or any other exit cancels every task in flight
(``ray.cancel(force=True)``); what was yielded is kept.

Time bounds (:func:`ray_timeout_s`: ``timeout_s``, ``--ray-timeout S``, else the
environment variable ``RENDEZVOUS_RAY_TIMEOUT_S``, else 60 s): joining (or starting)
a cluster that does not answer within the bound is refused (ScenarioError naming
the address). Ray itself retries a cluster that stopped answering without end (a
hung head) or ends the driver's process without a word after 60 s (a dead one);
while a map runs, a thread here asks the cluster for its resources every few
seconds, and when no answer came for the bound the map ends with
:class:`~rendezvous.errors.ClusterLost` naming the address (the CLI: exit 1, every
finished row kept). Ray's own limit in this process is set beyond the bound
(``RAY_gcs_rpc_server_reconnect_timeout_s``), so this message comes first. A lost
connection is not closed (``ray.shutdown`` would wait on the dead cluster) and
tasks in flight are not cancelled (nothing answers).

Workers: every task runs through :func:`_call`, which enters the driver's
working directory when the node has it (so relative paths mean what they mean
to the driver) and keeps the MuJoCo models the worker builds
(:func:`rendezvous.run.backends.use_model_cache`, as the process pool's workers
do). The job's runtime environment gives each worker one BLAS thread and the
driver's ``MUJOCO_GL``. Workers import
``rendezvous`` as installed on their node (Ray also puts the driver's working
directory first on their path): install the same version, with the same Ray and
Python, on every node. Only rows (or episode results) travel back.

Run directories (:meth:`RayExecutor.check_shared_dir`, ``--keep-runs``): the
driver writes a token file into the directory and a task on every node with
CPUs checks that the directory exists there, holds the token (it is the
driver's directory, not a node-local one of the same name) and can be written;
a node that fails is named in a :class:`~rendezvous.errors.ScenarioError`.
Nodes that join later are not checked (a failed write is that run's ``error``
row).
"""

from __future__ import annotations

import atexit
import logging
import math
import os
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from ..errors import ClusterLost, RendezvousError, ScenarioError, install_hint, real_number
from ..limits import warn_above_cpus

__all__ = ["RayExecutor", "connect", "resolve_address", "probe_dir", "ray_timeout_s", "abandoned",
           "DEFAULT_MAX_RETRIES", "OBJECT_STORE_BYTES", "DEFAULT_TIMEOUT_S", "TIMEOUT_ENV"]

DEFAULT_MAX_RETRIES = 3
"""Ray retries of a task whose worker or node died (Ray's own default)."""
OBJECT_STORE_BYTES = 128 * 2**20
"""Object store of a local Ray, bytes (rows are small; Ray's minimum is 75 MiB)."""
DEFAULT_TIMEOUT_S = 60.0
"""How long joining a cluster, or a cluster that stopped answering, is waited for, s."""
TIMEOUT_ENV = "RENDEZVOUS_RAY_TIMEOUT_S"
"""The environment variable that sets the bound when no ``--ray-timeout`` is given."""
MAX_TIMEOUT_S = 86_400.0
_REFRESH_S = 5.0
_END = object()
_RAY_RECONNECT_ENV = "RAY_gcs_rpc_server_reconnect_timeout_s"


def _ray():
    try:
        import ray
    except ImportError:
        raise ScenarioError("engine", f"ray needs an optional part: {install_hint('ray')}"
                            ) from None
    return ray


# ----------------------------------------------------------------------------- connecting


def _recorded_address() -> str | None:
    """The address the latest ``ray start`` on this machine recorded, if any."""
    try:
        from ray._private.utils import read_ray_address
    except ImportError:  # another Ray layout: leave the look-up to Ray itself
        return None
    try:
        return read_ray_address() or None
    except OSError:
        return None


def _answers(address: str, timeout_s: float = 2.0) -> bool:
    """Whether something accepts TCP connections at ``HOST:PORT`` (a ``ray://`` or
    other address that is not HOST:PORT is taken as answering)."""
    host, sep, port = address.rpartition(":")
    if not sep or not port.isdigit() or "://" in address:
        return True
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return True
    except OSError:
        return False


def resolve_address(address: str | None, *, environ=None, recorded: str | None = None
                    ) -> str | None:
    """The cluster to join, or None: start a local Ray (module docstring).

    Args:
      address: ``--address`` (None, ``"local"`` or an address).
      environ: the environment (default ``os.environ``): its ``RAY_ADDRESS``.
      recorded: the address the latest ``ray start`` recorded; used when it answers.
    """
    env = os.environ if environ is None else environ
    if address == "local":
        return None
    if address:
        return address
    if env.get("RAY_ADDRESS"):
        return env["RAY_ADDRESS"]
    if recorded and _answers(recorded):
        return recorded
    return None


def ray_timeout_s(value=None, *, environ=None) -> float:
    """The bound on joining and on losing a cluster, s: ``value``, else
    ``$RENDEZVOUS_RAY_TIMEOUT_S``, else :data:`DEFAULT_TIMEOUT_S`.

    Raises:
      ScenarioError: not a number in [1, 86400] (naming ``--ray-timeout`` or the variable).
    """
    env = os.environ if environ is None else environ
    field = "--ray-timeout"
    if value is None:
        if not env.get(TIMEOUT_ENV):
            return DEFAULT_TIMEOUT_S
        field, value = TIMEOUT_ENV, env[TIMEOUT_ENV]
        try:
            value = float(value)
        except ValueError:
            raise ScenarioError(field, f"must be a number of seconds, got {env[TIMEOUT_ENV]!r}"
                                ) from None
    if isinstance(value, bool) or not isinstance(value, int | float) or not (
            math.isfinite(real_number(field, value)) and 1.0 <= value <= MAX_TIMEOUT_S):
        raise ScenarioError(field, f"must be a number of seconds in [1, {MAX_TIMEOUT_S:g}], "
                                   f"got {value!r}")
    return float(value)


class _Joined:
    """``ray.init`` on a thread of its own, waited for at most ``timeout_s``.

    The thread lives until :meth:`release` (after ``ray.shutdown``): the processes of a
    local Ray are started with PR_SET_PDEATHSIG, which kills them when the *thread*
    that started them ends. A call that does not return in time is abandoned (the
    thread is a daemon; Ray's exit handler is removed, it would wait on the cluster).
    """

    def __init__(self, timeout_s: float, kwargs: dict):
        self._done = threading.Event()
        self._release = threading.Event()
        self.error: BaseException | None = None
        self.timed_out = False
        thread = threading.Thread(target=self._run, args=(kwargs,), name="rendezvous-ray-init",
                                  daemon=True)
        thread.start()
        if not self._done.wait(timeout_s):
            self.timed_out = True
            abandon()

    def _run(self, kwargs: dict) -> None:
        try:
            _ray().init(**kwargs)
        except BaseException as e:  # noqa: BLE001 - handed to the caller
            self.error = e
        finally:
            self._done.set()
        self._release.wait()

    def release(self) -> None:
        self._release.set()


_JOINED: _Joined | None = None


_ABANDONED = False


def abandoned() -> bool:
    """Whether this process gave up a Ray connection (:func:`abandon`): the program should
    then end with ``os._exit`` (``rendezvous.cli.main`` does), since Python's own exit
    runs Ray's core worker down against a cluster that does not answer."""
    return _ABANDONED


def abandon() -> None:
    """Give up this process's Ray connection without closing it (the cluster does not
    answer: ``ray.shutdown``, here or at exit, would wait on it)."""
    global _ABANDONED
    _ABANDONED = True
    try:
        from ray._private import worker

        atexit.unregister(worker.shutdown)
    except ImportError:  # pragma: no cover - another Ray layout
        pass


def _worker_env() -> dict[str, str]:
    return {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def connect(address: str | None = None, *, workers: int | None = None,
            timeout_s: float | None = None) -> tuple[bool, str]:
    """Connect this process to Ray (module docstring), within ``timeout_s``.

    Args:
      address: None, ``"local"`` or the address of a cluster.
      workers: CPUs of a local Ray (default: this machine's).
      timeout_s: the bound on joining (:func:`ray_timeout_s`; default its default).

    Returns:
      (owned, how): whether this call made the connection (so its owner closes
      it), and a sentence saying what it joined or started and how long it took.

    Raises:
      ScenarioError: ray is not installed, nothing answers at the address, or the
        cluster did not let this process join within ``timeout_s`` (naming the
        address and the bound).
    """
    global _JOINED
    ray = _ray()
    if ray.is_initialized():
        return False, "using this process's Ray connection"
    bound = ray_timeout_s(timeout_s)
    recorded = None if address else _recorded_address()
    target = resolve_address(address, recorded=recorded)
    common = dict(log_to_driver=False, logging_level=logging.ERROR,
                  runtime_env={"env_vars": _worker_env()})
    # Ray ends this process by itself after a cluster was gone for 60 s: beyond the bound
    os.environ.setdefault(_RAY_RECONNECT_ENV, str(int(bound + 60)))
    t0 = time.perf_counter()
    if target is None:
        n = workers or os.cpu_count() or 1
        warn_above_cpus(n, "CPUs of a local Ray")
        kwargs = dict(address="local", num_cpus=n, include_dashboard=False,
                      object_store_memory=OBJECT_STORE_BYTES,
                      _system_config={"worker_niceness": 0}, **common)
        field, what = "address", "a local Ray"
        how = f"started a local Ray with {n} CPU{'s' if n != 1 else ''}"
    else:
        field = "RAY_ADDRESS" if not address and os.environ.get("RAY_ADDRESS") else "address"
        what = f"the Ray cluster at {target}"
        if not address and field == "address":
            what += " (recorded by `ray start` in Ray's temp folder: ray_current_cluster)"
        if not _answers(target):
            raise ScenarioError(field, f"no Ray cluster answers at {target} (start one with "
                                       "`ray start --head`, or leave the address out to run "
                                       "on a local Ray)")
        kwargs = dict(address=target, **common)
        how = f"joined the Ray cluster at {target}"
    joined = _Joined(bound, kwargs)
    if joined.timed_out:
        hint = ("; --address local starts a local Ray instead" if target is not None else "")
        raise ScenarioError(field, f"{what} did not answer within {bound:g} s (the bound: "
                                   f"--ray-timeout or {TIMEOUT_ENV}){hint}")
    if joined.error is not None:
        joined.release()
        e = joined.error
        if isinstance(e, ConnectionError | RuntimeError | ValueError):
            raise ScenarioError(field, f"cannot join {what}: "
                                       f"{str(e).splitlines()[0] if str(e) else e!r}") from None
        raise e
    _JOINED = joined
    return True, f"{how} in {time.perf_counter() - t0:.1f} s"


def _disconnect() -> None:
    """``ray.shutdown`` of a connection :func:`connect` made, and its thread let go."""
    global _JOINED
    _ray().shutdown()
    if _JOINED is not None:
        _JOINED.release()
        _JOINED = None


def _gcs_address() -> str:
    """The address of the cluster this process is connected to (for messages)."""
    try:
        return str(_ray().get_runtime_context().gcs_address)
    except Exception:  # noqa: BLE001 - only a label
        return "(unknown address)"


class _Health(threading.Thread):
    """Asks the cluster for its resources every ``period_s`` on a thread of its own, so a
    call that never returns (a hung cluster) holds up nothing: ``last_ok`` (monotonic
    time of the last answer) falls behind instead.

    Attributes:
      answered: set at the first answer. cpus: the cluster's CPUs then. nodes: its
        live nodes at the first answer. last_ok: time of the last answer (monotonic, s).
    """

    def __init__(self, period_s: float = _REFRESH_S):
        super().__init__(name="rendezvous-ray-health", daemon=True)
        self.period_s = period_s
        self.last_ok = time.monotonic()
        self.cpus: int | None = None
        self.nodes = 0
        self.answered = threading.Event()
        self._stop_event = threading.Event()

    def run(self) -> None:
        ray = _ray()
        while not self._stop_event.is_set():
            try:
                cpus = int(ray.cluster_resources().get("CPU", 0))
                if not self.answered.is_set():
                    self.nodes = sum(1 for n in ray.nodes() if n.get("Alive"))
            except Exception:  # noqa: BLE001 - no answer is the answer
                cpus = None
            if cpus is not None and not self._stop_event.is_set():
                self.cpus, self.last_ok = cpus, time.monotonic()
                self.answered.set()
            self._stop_event.wait(self.period_s)

    def silent_s(self) -> float:
        return time.monotonic() - self.last_ok

    def stop(self) -> None:
        self._stop_event.set()


# ----------------------------------------------------------------------------- on a worker


def _call(fn: Callable, task, cwd: str):
    """Run one job on a Ray worker (module docstring)."""
    from ..run.backends import use_model_cache

    if os.getcwd() != cwd and os.path.isdir(cwd):
        os.chdir(cwd)
    use_model_cache()
    return fn(task)


def probe_dir(path: str, token: str) -> str | None:
    """On a node: None when ``path`` is the driver's directory (it holds the file
    ``token``) and can be written here, else why not."""
    p = Path(path)
    if not p.is_dir():
        return f"{path} does not exist there"
    if not (p / token).is_file():
        return f"{path} there is not the driver's directory (the driver's files are not in it)"
    probe = p / f"{token}-{uuid.uuid4().hex}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        return f"cannot write {path} there ({e})"
    return None


def _probe_on_node(path: str, token: str) -> tuple[str, str | None]:
    import ray

    return ray.util.get_node_ip_address(), probe_dir(path, token)


# ----------------------------------------------------------------------------- the executor


def _check_retries(max_retries) -> int:
    if isinstance(max_retries, bool) or not isinstance(max_retries, int) or max_retries < 0:
        raise ScenarioError("max_retries", f"must be an integer >= 0, got {max_retries!r}")
    return max_retries


class RayExecutor:
    """Jobs as Ray tasks on a cluster or a local Ray (module docstring).

    Connects on construction and prints one line to stderr saying what it joined.

    Args:
      address: None, ``"local"`` or a cluster's address (:func:`connect`).
      workers: CPUs of a local Ray, if one is started.
      max_retries: Ray retries of a task whose worker or node dies, >= 0.
      timeout_s: the bound on joining and on a cluster that stopped answering, s
        (:func:`ray_timeout_s`: default ``$RENDEZVOUS_RAY_TIMEOUT_S``, else 60).

    Attributes:
      workers: the cluster's CPUs (refreshed every few seconds while a map runs).
      how: what :func:`connect` did.
      address: the cluster's address.
    """

    def __init__(self, *, address: str | None = None, workers: int | None = None,
                 max_retries: int = DEFAULT_MAX_RETRIES, timeout_s: float | None = None):
        self.address = address
        self.local_workers = workers
        self.max_retries = _check_retries(max_retries)
        self.timeout_s = ray_timeout_s(timeout_s)
        self._owned = False
        self._health: _Health | None = None
        self._connect()

    def _connect(self) -> None:
        ray = _ray()
        if ray.is_initialized():
            self.how = "using this process's Ray connection"
            self.address = _gcs_address()
            self._watch()
            return
        self._owned, self.how = connect(self.address, workers=self.local_workers,
                                        timeout_s=self.timeout_s)
        self.address = _gcs_address()
        self._watch()
        health = self._health
        print(f"rendezvous: ray: {self.how}; {self.workers} CPUs on {health.nodes} node"
              f"{'s' if health.nodes != 1 else ''}", file=sys.stderr)

    def _watch(self) -> None:
        """Start the health thread (if not running) and wait for its first answer."""
        if self._health is None or not self._health.is_alive():
            self._health = _Health(min(_REFRESH_S, self.timeout_s / 4))
            self._health.start()
        if not self._health.answered.wait(self.timeout_s):
            self._give_up()
            raise ScenarioError("address", f"the Ray cluster at {self.address} did not "
                                           f"answer within {self.timeout_s:g} s (the bound: "
                                           f"--ray-timeout or {TIMEOUT_ENV})")
        self.workers = self._health.cpus

    def _check_alive(self) -> None:
        """Raise ClusterLost when the cluster has not answered for the bound."""
        silent = self._health.silent_s()
        if silent > self.timeout_s:
            self._give_up()
            raise ClusterLost(self.address, f"the Ray cluster at {self.address} has not "
                                            f"answered for {silent:.0f} s (the bound: "
                                            f"--ray-timeout or {TIMEOUT_ENV}, "
                                            f"{self.timeout_s:g} s)")
        if self._health.cpus is not None:
            self.workers = self._health.cpus

    def _give_up(self) -> None:
        """The cluster is gone: stop asking, never close (it would wait on the cluster)."""
        self._stop_watch()
        if self._owned:
            self._owned = False
            abandon()

    def _stop_watch(self) -> None:
        if self._health is not None:
            self._health.stop()
            self._health = None

    def _window(self) -> int:
        return 2 * max(1, self.workers)

    def _close(self) -> None:
        self._stop_watch()
        if self._owned:
            self._owned = False
            _disconnect()

    def _lost(self, exc: BaseException) -> str:
        text = str(exc).strip().splitlines()
        first = text[0][:300] if text else ""
        return (f"lost on the Ray cluster after {self.max_retries} retries "
                f"({type(exc).__name__}: {first})")

    def map_unordered(self, fn: Callable, tasks: Iterable, *,
                      on_lost: Callable | None = None) -> Iterator:
        """Yield ``fn(task)`` for each task, in completion order (module docstring).

        Raises:
          ClusterLost: the cluster did not answer for ``timeout_s`` (or failed); the
            results yielded before are the ones that finished.
        """
        ray = _ray()
        from ray.exceptions import RayError, RayTaskError, TaskCancelledError

        if not ray.is_initialized():
            self._connect()
        else:
            self._watch()
        remote = ray.remote(_call).options(num_cpus=1, max_retries=self.max_retries,
                                           retry_exceptions=False)
        cwd = os.getcwd()
        pending: dict = {}
        it = iter(tasks)
        lost = False

        def top_up() -> None:
            while len(pending) < self._window():
                task = next(it, _END)
                if task is _END:
                    return
                pending[remote.remote(fn, task, cwd)] = task

        try:
            top_up()
            while pending:
                try:
                    ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                except (RayError, ConnectionError) as e:  # the cluster itself, not a task
                    self._give_up()
                    raise ClusterLost(self.address, f"the Ray cluster at {self.address} "
                                                    f"failed ({type(e).__name__}: "
                                                    f"{str(e).strip()[:300]})") from e
                self._check_alive()
                for ref in ready:
                    task = pending.pop(ref)
                    try:
                        result = ray.get(ref)
                    except TaskCancelledError:
                        raise
                    except RayTaskError as e:  # the job raised: as the process pool does
                        cause = getattr(e, "cause", None)
                        if isinstance(cause, BaseException):
                            raise cause from None
                        raise
                    except RayError as e:  # its worker or node died past the retries
                        if on_lost is None:
                            raise RendezvousError(self._lost(e)) from e
                        result = on_lost(task, self._lost(e))
                    top_up()
                    yield result
        except ClusterLost:
            lost = True  # nothing answers: cancelling the tasks would wait on the cluster
            raise
        except BaseException:
            for ref in pending:
                try:
                    ray.cancel(ref, force=True)
                except Exception:  # noqa: BLE001 - cancelling what is left, best effort
                    pass
            raise
        finally:
            if not lost:
                self._close()

    def check_shared_dir(self, path) -> None:
        """Make ``path`` and check that every node with CPUs can write it (module
        docstring); raises ScenarioError naming ``--keep-runs``."""
        ray = _ray()
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        if not ray.is_initialized():
            self._connect()
        path = Path(path).absolute()
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ScenarioError("--keep-runs", f"cannot create {path}: {e}") from None
        token = f".rendezvous-probe-{uuid.uuid4().hex}"
        (path / token).write_bytes(b"")
        try:
            nodes = [n for n in ray.nodes()
                     if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) > 0]
            probe = ray.remote(_probe_on_node)
            refs = [probe.options(num_cpus=0, scheduling_strategy=NodeAffinitySchedulingStrategy(
                node_id=n["NodeID"], soft=False)).remote(str(path), token) for n in nodes]
            try:
                answers = ray.get(refs, timeout=120)
            except ray.exceptions.GetTimeoutError:
                raise ScenarioError("--keep-runs", f"a node did not answer the check of {path} "
                                                   "in 120 s") from None
        finally:
            (path / token).unlink(missing_ok=True)
        bad = [(ip, why) for ip, why in answers if why]
        if bad:
            more = f" (and {len(bad) - 1} more nodes)" if len(bad) > 1 else ""
            raise ScenarioError(
                "--keep-runs", f"node {bad[0][0]}: {bad[0][1]}{more}. Run directories on a "
                "cluster need a path that every node can write (a shared file system mounted "
                "at the same place, as --out): choose --out there, or leave --keep-runs off "
                "(the rows do not need it)")
