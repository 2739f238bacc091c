"""``hrstereo batch`` on Dask distributed: worker processes on this machine (``--workers N``,
a ``LocalCluster``) or an existing cluster (``--scheduler``).

One task per pair, carrying only paths and returning a small dict: each worker reads the images
and writes the outputs itself, on a file system every worker sees. A worker process builds its
pipeline (loads the model) once and keeps it for every pair it gets. Each task asks for the
memory one pair needs as the worker resource ``MEMORY`` (bytes), so that no worker takes on
more pairs at once than its memory holds. Resume, atomic outputs, the manifest and the summary
are the serial batch's own steps (:mod:`hrstereo.pipeline.files`).

Dask is imported here only, and only when a cluster is asked for: the drone never needs it.
"""
from __future__ import annotations

import contextlib
import itertools
import logging
import os
import threading
from pathlib import Path

from . import __version__
from .errors import ConfigError
from .pipeline.files import (PairBusy, clear_after_crash, done_with, log_outcome,
                             record_outcomes, run_pair, start_batch)
from .pipeline.outputs import OutputSpec
from .pipeline.ppsr import pipeline_peak_bytes

_log = logging.getLogger(__name__)

EXTRA = "pip install 'hrstereo[cluster]'"
#: The worker resource a pair asks for, in bytes (``dask worker --resources MEMORY=16e9``).
RESOURCE = "MEMORY"
#: A pair whose worker process dies this often while on it is failed, not tried again.
CRASHES_ALLOWED = 2
CONNECT_TIMEOUT_S = 5
#: How often a batch that waits for an external cluster's first worker says so.
WAIT_LOG_S = 30
#: A worker process's own memory, with the pipeline built (imports, onnxruntime, the model):
#: measured 474 MiB peak at 1028x752, of which the pair's arrays are 163 MiB.
WORKER_BASELINE_BYTES = 320 * 2**20


def import_distributed():
    """``distributed``, or one ConfigError that names the extra to install."""
    try:
        import distributed
    except ImportError as e:
        raise ConfigError(f"--workers and --scheduler run on Dask distributed, which is not "
                          f"installed here ({e}); install the cluster extra: {EXTRA}") from None
    return distributed


def usable_cores():
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


# --- on a worker -------------------------------------------------------------------------

_pipelines = {}
_pipelines_lock = threading.Lock()  # a worker with several threads builds it once


def threads_per_pair(tasks):
    """The cores shared among ``tasks`` pairs that run at once in one machine or worker."""
    return max(1, usable_cores() // max(1, tasks))


def _worker_pipeline(recipe, task_threads):
    """This process's pipeline for ``recipe``, built on its first pair and kept."""
    key = repr(sorted(recipe.items()))
    with _pipelines_lock:
        if key not in _pipelines:
            from .pipeline import Pipeline
            kw = dict(recipe)
            if kw.get("threads") is None:
                # Dask sets OMP_NUM_THREADS=1 in its workers; share the cores among the worker's
                # task threads instead, so that one pair at a time still uses them all
                kw["threads"] = threads_per_pair(task_threads)
            _pipelines.clear()  # another recipe (a new batch on a long-lived worker)
            pipe = Pipeline(**kw)
            _pipelines[key] = (pipe, pipe.describe()["model"]["sha256"])
        return _pipelines[key]


def process_on_worker(spec, folder, *, recipe, digest, ply, outputs, resume=True):
    """The task of one pair: :func:`run_pair` with this worker's pipeline; a small dict back.
    With ``resume``, a pair found done with ``digest`` (a retry whose first try wrote it) is
    not redone; with ``--force`` it is."""
    from distributed import get_worker
    worker = get_worker()
    base = {"pair": spec.name, "worker": worker.address, "hrstereo": __version__}
    if resume and done_with(folder, digest):
        # a retry: the first try wrote it all, then its worker died before the result was read
        # (perhaps before it removed its lock)
        with contextlib.suppress(PairBusy, OSError):
            clear_after_crash(folder)
        return {**base, "status": "done", "seconds": 0.0, "error": None, "written_before": True}
    pipe, sha = _worker_pipeline(recipe, worker.state.nthreads)
    return {**base, **run_pair(pipe, spec, folder, ply=ply, outputs=outputs, log=False),
            "model_sha256": sha}


# --- on the client -----------------------------------------------------------------------

def pair_bytes(pairs, params):
    """The memory one pair needs (:func:`pipeline_peak_bytes`), from the first readable pair's
    size: a campaign's pairs come from one rig. None if none can be read (each fails alone)."""
    from .io import read_image
    band = params["ppsr"]["max_mean_band"] or params["sgbmp"]["max_band"]
    for spec in pairs:
        try:
            h, w = read_image(spec.left).shape[:2]
        except (OSError, ValueError):
            continue
        return pipeline_peak_bytes(w, h, band)
    return None


def _gib(n):
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / 2**20:.1f} MiB"


def _usable_fraction():
    """The share of a worker's memory limit that its pairs may fill: Dask pauses a worker
    at ``distributed.worker.memory.pause`` (and kills it at ``terminate``)."""
    import dask
    for key in ("pause", "terminate"):
        f = dask.config.get(f"distributed.worker.memory.{key}")
        if f:
            return float(f)
    return 1.0


@contextlib.contextmanager
def local_client(distributed, workers, need):
    """A LocalCluster of ``workers`` processes with one task thread each and an equal share of
    this machine's memory; what of it pairs may use (below Dask's pause threshold, less the
    process itself) is declared as the ``MEMORY`` resource. Yields its client."""
    import dask
    import psutil  # a dependency of distributed
    total = psutil.virtual_memory().total
    memory = total // workers
    usable = int(memory * _usable_fraction()) - WORKER_BASELINE_BYTES
    if need is not None and need > usable:
        fit = int(total * _usable_fraction() // (need + WORKER_BASELINE_BYTES))
        advice = f"use --workers {fit} or fewer" if fit >= 1 else \
            "this machine's memory cannot hold one"
        raise ConfigError(f"a pair needs about {_gib(need)} (and a worker process "
                          f"{_gib(WORKER_BASELINE_BYTES)} more) but {workers} workers get "
                          f"{_gib(memory)} each of this machine's {_gib(total)}: {advice}")
    if workers > usable_cores():
        _log.warning("%d workers on %d cores: they share cores, no faster than %d", workers,
                     usable_cores(), usable_cores())
    # Dask starts its workers with MALLOC_TRIM_THRESHOLD_ set, which turns off glibc's
    # adaptive mmap threshold: every large array is then mapped and faulted in afresh, and a
    # 1028x752 pair takes 11% longer (docs/benchmarks.md). The rest of its environment stays.
    spawn_env = dask.config.get("distributed.nanny.pre-spawn-environ")
    environ = {k: v for k, v in spawn_env.items() if k != "MALLOC_TRIM_THRESHOLD_"}
    # a nanny also writes its variables into this process's environment, which later workers
    # inherit: Dask's own value goes for the cluster's life (a user's other value stays)
    dask_value = str(spawn_env.get("MALLOC_TRIM_THRESHOLD_"))
    inherited = os.environ.get("MALLOC_TRIM_THRESHOLD_")
    if inherited == dask_value:
        del os.environ["MALLOC_TRIM_THRESHOLD_"]
    # Its statistical profiler samples every thread's stack every 10 ms for the dashboard,
    # which --workers does not start.
    with dask.config.set({"distributed.scheduler.allowed-failures": CRASHES_ALLOWED - 1,
                          "distributed.nanny.pre-spawn-environ": environ,
                          "distributed.worker.profile.enabled": False}):
        try:
            with distributed.LocalCluster(n_workers=workers, threads_per_worker=1,
                                          processes=True, memory_limit=memory,
                                          resources={RESOURCE: usable},
                                          dashboard_address=None) as cluster:
                with distributed.Client(cluster) as client:
                    yield client
        finally:
            if inherited == dask_value:
                os.environ["MALLOC_TRIM_THRESHOLD_"] = inherited


@contextlib.contextmanager
def remote_client(distributed, scheduler):
    """A client of the scheduler at ``scheduler`` (an address or a scheduler file), once at
    least one worker has joined it."""
    try:
        if Path(scheduler).is_file():
            client = distributed.Client(scheduler_file=scheduler, timeout=CONNECT_TIMEOUT_S)
        else:
            client = distributed.Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        raise ConfigError(f"cannot reach the Dask scheduler at {scheduler} within "
                          f"{CONNECT_TIMEOUT_S} s: {e}") from None
    with client:
        while True:  # a batch job's workers may still be starting
            try:
                client.wait_for_workers(1, timeout=WAIT_LOG_S)
                break
            except (TimeoutError, distributed.TimeoutError):
                _log.warning("no worker has joined the scheduler at %s yet; waiting",
                             scheduler)
        yield client


def _workers(client):
    """The scheduler's record of every worker: {} while it cannot be read (a moment's
    reconnection), None once the client is closed."""
    if client.status in ("closing", "closed"):
        return None
    try:
        try:
            info = client.scheduler_info(n_workers=-1)  # some versions list 5 by default
        except TypeError:
            info = client.scheduler_info()
    except (OSError, TimeoutError, RuntimeError) as e:
        _log.warning("cannot read the Dask scheduler's workers now: %s", e)
        return {}
    return info.get("workers", {})


def _restrictions(client, need):
    """The resources each task asks for: ``MEMORY`` where the workers declare it."""
    workers = (_workers(client) or {}).values()
    offered = [w.get("resources", {}).get(RESOURCE) for w in workers]
    offered = [m for m in offered if m is not None]
    if need is None:
        return None
    if not offered:
        _log.warning("the cluster's workers declare no %s resource, so each of their threads "
                     "takes a pair whatever its memory (a pair needs about %s): start them "
                     "with --resources %s=BYTES", RESOURCE, _gib(need), RESOURCE)
        return None
    if max(offered) < need:
        raise ConfigError(f"a pair needs about {_gib(need)} and the largest worker offers "
                          f"{RESOURCE}={_gib(max(offered))}: no worker could take one")
    return {RESOURCE: need}


def _outcome(distributed, future, spec, folder):
    """A finished task's outcome dict; None if it never ran to an end (cancelled: the
    scheduler was lost)."""
    if future.status == "finished":
        return future.result()
    if future.status != "error":
        return None
    exc = future.exception()
    worker = None
    if isinstance(exc, distributed.KilledWorker):
        deaths = getattr(exc, "allowed_failures", CRASHES_ALLOWED - 1) + 1
        worker = getattr(getattr(exc, "last_worker", None), "address", None)
        text = (f"its worker process died {deaths} times while on it (killed, out of memory "
                "or crashed); not tried again")
        with contextlib.suppress(PairBusy, OSError):  # what the dead writer left
            clear_after_crash(folder)
    else:
        text = f"{type(exc).__name__}: {exc}"
    return {"pair": spec.name, "status": "failed", "error": text, "worker": worker}


def _capacity(workers, need, restricted):
    """How many pairs ``workers`` can run at once: each worker's threads, fewer where its
    MEMORY resource holds fewer pairs; with ``restricted`` tasks, none on a worker without
    the resource (they cannot run there)."""
    slots = 0
    for w in workers.values():
        memory = w.get("resources", {}).get(RESOURCE)
        if memory is None:
            fits = 0 if restricted else w["nthreads"]
        else:
            fits = int(memory // need) if need else w["nthreads"]
        slots += min(w["nthreads"], fits)
    return slots


def _run_windowed(distributed, client, batch, need, *, out, recipe, ply, outputs, resume):
    """Submit the pairs so that no more are in flight than the workers run at once, and count
    each as it ends. A worker that dies costs a retry to every task the scheduler had sent it,
    running or waiting; with none waiting, a crash costs only the pair it was on. If the
    scheduler is lost, what was not done is counted as not run."""
    from dask.base import tokenize
    summary, digest = batch.summary, batch.digest
    restrictions = _restrictions(client, need)
    pending = iter(batch.todo)
    in_flight = {}
    ended = distributed.as_completed()
    lost = False

    def submit():
        nonlocal lost
        workers = _workers(client)
        if workers is None:
            lost = True
            return
        n = _capacity(workers, need, restrictions is not None) - len(in_flight)
        for spec in itertools.islice(pending, max(n, 0 if in_flight else 1)):
            # the output folder in the key: two campaigns on one scheduler, with the same
            # parameters and pair names, must not share a task
            key = f"hrstereo-pair-{spec.name}-{tokenize(str(out / spec.name), digest)}"
            future = client.submit(process_on_worker, spec, out / spec.name, key=key,
                                   resources=restrictions, pure=False, retries=0,
                                   recipe=recipe, digest=digest, ply=ply, outputs=outputs,
                                   resume=resume)
            in_flight[future.key] = spec
            ended.add(future)

    submit()
    for future in ended:
        spec = in_flight.pop(future.key)
        outcome = _outcome(distributed, future, spec, out / spec.name)
        future.release()  # its small result is read: the worker need not keep it
        if outcome is None:
            lost = True
            summary.not_run.append(spec.name)
            continue
        log_outcome(outcome)
        record_outcomes(summary, batch.manifest, [outcome], batch.model_sha256, batch.redone)
        if batch.bar is not None:
            batch.bar.update(1)
        if not lost:
            submit()
    summary.not_run.extend(s.name for s in pending)  # never sent: the scheduler went first
    if summary.not_run:
        _log.error("lost the Dask scheduler: %d pairs not run; run the same command again to "
                   "resume", len(summary.not_run))


def run_batch_on_cluster(recipe, pairs, out, *, workers=None, scheduler=None, ply=False,
                         resume=True, progress=None, outputs=OutputSpec()):
    """:func:`hrstereo.pipeline.files.run_batch` on Dask: ``workers`` local processes, or the
    cluster whose scheduler is ``scheduler``.

    Parameters
    ----------
    recipe : dict
        The :class:`~hrstereo.pipeline.Pipeline` keywords (``model``, ``guide``, parameters):
        each worker builds its own from them.

    Returns
    -------
    BatchSummary
    """
    if (workers is None) == (scheduler is None):
        raise ConfigError("give one of --workers and --scheduler")
    if workers is not None and workers < 1:  # before a folder or a manifest line is made
        raise ConfigError(f"--workers must be at least 1, got {workers}")
    distributed = import_distributed()
    from .pipeline import Pipeline
    out = Path(out).resolve()
    recipe = dict(recipe)
    if recipe.get("model"):
        recipe["model"] = str(Path(recipe["model"]).resolve())
    params = Pipeline(**recipe).describe()  # a bad parameter fails here, before any worker
    b = start_batch(params, pairs, out, ply=ply, resume=resume, progress=progress,
                    outputs=outputs)
    try:
        if not b.todo:
            return b.summary
        need = pair_bytes(b.todo, params)
        if workers is not None:
            if recipe.get("threads") is None:  # the cores shared among the workers
                recipe["threads"] = threads_per_pair(workers)
            opened = local_client(distributed, workers, need)
        else:
            opened = remote_client(distributed, scheduler)
        with opened as client:
            _run_windowed(distributed, client, b, need, out=out, recipe=recipe, ply=ply,
                          outputs=outputs, resume=resume)
    finally:
        if b.bar is not None:
            b.bar.close()
    return b.summary
