"""`jaxgrasp benchmark build|execute --ray [ADDRESS]`: a build's episodes, or their execution in
MuJoCo, on Ray workers.

    build_benchmark('runs/bench', s, ray='local', workers=4)   # a Ray on this machine
    build_benchmark('/shared/bench', s, ray='auto')             # the cluster of `ray start`
    execute_build('/shared/bench', ray='auto')                  # Table IV, the same way

`ADDRESS` is 'local' (start a Ray on this machine, its servers on loopback only, no dashboard,
`workers` CPUs), 'auto' (the running cluster that `ray start` made on this machine's node) or
HOST:PORT of a cluster's head (ray://HOST:PORT: through Ray Client). An address is checked
before any work (`check_address`: a TCP connection within `CONNECT_SECONDS`), and Ray's own
connection is given up on after as long. A Ray that this process has already initialized (a
notebook, a test) is used as it is, whatever the address.

One actor per worker (`EpisodeBuilder`), one CPU each: an actor is one process that loads the
model and compiles the episode once, in its constructor (the build's `start`:
`build._worker_start` with the settings and the episode builder bound), then builds episode
after episode (`run`: `build._build_job`). Tasks with a per-process cache would do the same on a
good day, but Ray may start a task on any of its idle worker processes, so a build could pay the
model load and the compile many times; an actor pins both to one process. Each actor is given
one episode at a time, the next when it is done, so a slow episode holds up one actor only.

Each actor writes its episode file itself, atomically, as a build's worker process does
(`build._build_episode`): the episode files are the state, so a build that stops (the driver
killed, the cluster gone) resumes with the same command and loses only the episodes in flight.
So every node must see the output folder at the same path: on a cluster of several machines,
OUT lies on a shared filesystem (NFS, Lustre, ...), and the driver resolves it to an absolute
path. The folder's lock is the driver's, as for `--workers`.

An actor that dies (killed, out of memory, its node lost) is replaced by a new one and its
episode built again; an episode whose actor dies `MAX_TRIES` times ends the build with one
error (the build's `build.WorkerLostError`) naming --ray and the episode. An error raised in an
episode ends the build with that error, as the one-process build raises it. The tables are those
of a one-process build (but the decision times): a row depends only on its pair, seed and
settings.

`benchmark execute --ray` runs the same loop (`execution.execute_build`): its `start` loads the
folder's tables and makes its executor (the models) once per actor, its `run` executes one
episode and writes its file, as the one-process run does; the messages name it (`Work`).

The module imports nothing of the build or the execution (which import it): what a worker runs
comes in as functions, pickled by reference, so each actor imports their modules itself.
"""

from __future__ import annotations

import collections
import contextlib
import os
import re
import socket
import threading
import warnings
from pathlib import Path
from typing import NamedTuple

#: Builds of one episode (an actor that died while building it, then the next) before giving up.
MAX_TRIES = 3
#: Seconds to reach a cluster at --ray HOST:PORT or 'auto' before giving up (Ray itself waits on
#: an address that accepts connections but is no Ray, without a limit).
CONNECT_SECONDS = 20
_ADDRESS = re.compile(r"(ray://)?(?P<host>\[[0-9a-fA-F:.]+\]|[^\s:/]+):(?P<port>\d{1,5})")
_INSTALL = "pip install -e '.[cluster]'"


class Work(NamedTuple):
    """How the messages name a command's work on Ray: `benchmark {command}`, 'the Ray worker
    {doing} episode {episode}' (`episode` formatted with the job's `pair` and `k`), and
    `workers`, the command's flag of the number of actors."""

    command: str
    doing: str
    episode: str
    workers: str


#: `benchmark build`'s wording: its jobs are (OUT, pair, k), k the episode of the pair.
BUILD = Work("build", "building", "{pair} #{k}", "--workers")


def check_address(address: str) -> None:
    """ValueError naming --ray unless `address` is 'local', 'auto' or [ray://]HOST:PORT, or when
    Ray is not installed; for HOST:PORT, also when nothing accepts a connection there."""
    if address not in ("local", "auto"):
        match = _ADDRESS.fullmatch(address)
        if match is None or not 0 < int(match["port"]) < 65536:
            raise ValueError(f"--ray: expected local, auto or HOST:PORT (a Ray cluster's head, "
                             f"e.g. head-node:6379), got {address!r}")
    import_ray()
    if address not in ("local", "auto"):
        host = match["host"].strip("[]")
        try:
            socket.create_connection((host, int(match["port"])), timeout=CONNECT_SECONDS).close()
        except OSError as err:
            raise ValueError(f"--ray {address}: cannot reach a Ray cluster there "
                             f"({err.strerror or err}); start one with `ray start --head` on "
                             "its head node, or use --ray local") from None


def import_ray():
    """The `ray` module; ValueError naming --ray and the extra when it is not installed."""
    try:
        import ray
    except ImportError:
        raise ValueError(f"--ray: Ray is not installed; install it with `{_INSTALL}`") from None
    return ray


class EpisodeBuilder:
    """A Ray actor's process (made remote by `build_with_ray`): `start()` once, then `run(job)`
    per episode."""

    def __init__(self, start, run) -> None:
        start()
        self._run = run

    def build(self, job) -> str | None:
        """Builds (or executes) and saves the episode `job` = (OUT, pair, k); `run`'s line."""
        return self._run(job)


def build_with_ray(todo, start, run, address: str, bar, workers: int | None = None,
                   lost=ValueError, what: Work = BUILD) -> None:
    """Builds the episodes `todo` on Ray actors, one `bar` update each.

    Args:
      todo: the episodes, (OUT, pair, k) each.
      start: `start()` sets up an actor's process (its scorer, frontend and episode builder).
      run: `run(job)` builds and saves the episode `job` in a started process; a line it
        returns is printed above `bar`.
      address: 'local', 'auto' or HOST:PORT (see the module docstring).
      workers: actors; None: the cluster's CPUs (with 'local': this machine's CPU count). With
        'local' it is also the local Ray's CPUs.
      lost: the error class of an episode whose actors keep dying.
      what: the command, as the messages name it (`BUILD`: `benchmark build`).

    Raises:
      ValueError: Ray is not installed, the cluster cannot be reached, or it has fewer CPUs
        than `workers`.
      lost: the actors building one episode died `MAX_TRIES` times.
    """
    ray = import_ray()
    started = _connect(ray, address, workers)
    try:
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if workers is not None and workers > cpus:
            raise ValueError(f"{what.workers} {workers}: the Ray cluster at --ray {address} "
                             f"has {cpus} CPUs (each worker takes one)")
        count = min(workers or max(cpus, 1), len(todo))
        todo = [(Path(out).absolute(), pair, k) for out, pair, k in todo]
        _build_on_actors(ray, todo, start, run, count, bar, f"--ray {address}", lost, what)
    finally:
        if started:
            ray.shutdown()


def _connect(ray, address: str, workers: int | None) -> bool:
    """Connects this process to Ray at `address`; True when it started that Ray (then it is
    this process's to shut down), False when it joined one (or Ray was already initialized)."""
    if ray.is_initialized():
        return False
    if address == "local":
        with _loopback(ray), warnings.catch_warnings():
            # JAX warns of every fork; Ray's fork execs its servers at once.
            warnings.filterwarnings("ignore", r"os\.fork\(\) was called", RuntimeWarning)
            ray.init(address="local", num_cpus=workers or os.cpu_count() or 1,
                     include_dashboard=False)
        return True
    # Ray waits without a limit on an address that accepts connections but is no Ray's: the
    # wait runs in a thread that the build leaves behind when it gives up.
    failed = []

    def connect():
        try:
            ray.init(address=address)
        except BaseException as err:   # reported by the caller's thread
            failed.append(err)

    thread = threading.Thread(target=connect, daemon=True, name="ray-connect")
    thread.start()
    thread.join(CONNECT_SECONDS)
    if thread.is_alive():
        raise ValueError(f"--ray {address}: no Ray cluster answered within {CONNECT_SECONDS} s")
    if failed:
        err = failed[0]
        if isinstance(err, (ConnectionError, RuntimeError, TimeoutError, ValueError)):
            first = (str(err).strip().splitlines() or [type(err).__name__])[0]
            raise ValueError(f"--ray {address}: cannot connect to the Ray cluster ({first})") \
                from None
        raise err
    return False


@contextlib.contextmanager
def _loopback(ray):
    """Starts a local Ray with every server on loopback: on Linux Ray replaces 127.0.0.1 by the
    machine's address unless its cluster support is off (its switch for Windows and macOS, read
    from the environment by the processes it starts, and by the driver at import)."""
    name = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
    constants = getattr(getattr(ray, "_private", None), "ray_constants", None)
    old_env, old_flag = os.environ.get(name), getattr(constants, "ENABLE_RAY_CLUSTER", None)
    os.environ[name] = "0"
    if old_flag is not None:
        constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        if old_env is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = old_env
        if old_flag is not None:
            constants.ENABLE_RAY_CLUSTER = old_flag


def _build_on_actors(ray, todo, start, run, count: int, bar, flag: str, lost,
                     what: Work) -> None:
    """`todo` on `count` actors, one episode each at a time; a dead actor is replaced and its
    episode queued again, first."""
    from ray.exceptions import RayActorError, RayTaskError

    actor_class = ray.remote(num_cpus=1, max_restarts=0)(EpisodeBuilder)
    queue, tries, running = collections.deque(todo), collections.Counter(), {}
    actors, done = [], 0

    def new_actor():
        actors.append(actor_class.remote(start, run))
        return actors[-1]

    def give(actor) -> None:
        if queue:
            job = queue.popleft()
            running[actor.build.remote(job)] = actor, job

    try:
        for _ in range(count):
            give(new_actor())
        while running:
            [ref], _ = ray.wait(list(running), num_returns=1)
            actor, job = running.pop(ref)
            try:
                line = ray.get(ref)
            except RayActorError as err:
                tries[job] += 1
                if tries[job] >= MAX_TRIES:
                    raise lost(_lost_message(job, err, done, len(todo), flag, what)) from None
                actors.remove(actor)
                ray.kill(actor)
                actor = new_actor()
                queue.appendleft(job)
            except RayTaskError as err:   # the episode's own error, raised as one process does
                raise err.cause from err
            else:
                done += 1
                if line is not None:
                    with bar.external_write_mode():
                        print(line, flush=True)
                bar.update()
            give(actor)
    finally:
        for actor in actors:
            with contextlib.suppress(Exception):   # a lost node's actors are gone already
                ray.kill(actor)


def _lost_message(job, err, saved: int, total: int, flag: str, what: Work) -> str:
    _, pair, k = job
    first = (str(err).strip().splitlines() or [type(err).__name__])[0]
    return (f"benchmark {what.command} {flag}: the Ray worker {what.doing} episode "
            f"{what.episode.format(pair=pair, k=k)} died {MAX_TRIES} times (the last: {first}); "
            f"killed, e.g. out of memory: try fewer {what.workers}; {saved} of the {total} "
            f"episodes to {what.command} were saved: rerun the same command to resume")
