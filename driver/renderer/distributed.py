"""Rendering on a Dask cluster: the plain render's passes, rendered by worker processes and
merged by the client through the pass loop (manylights.renderer.passloop), in order.

A pass is (seed, first sample index, count, pixels, ranges); any process holding the scene
can render any pass, so the client ships the Scene (numpy arrays and dataclasses: it
pickles; a scene changed after loading, e.g. a smaller film, goes as it is): every pass task
carries the pickled bytes (13 KB for cornell-36, 450 KB for many-1000, against 12 MB of
samples coming back from a 16-spp pass at 256x256) and a token (a hash of them), and a
worker unpickles them only on its first pass. A task that carries its data can be run by
any worker, a restarted one included, with no dependency to lose or to pin it to a worker.
Each worker builds its OpenCL context, program and scene buffers once, on its first pass,
and keeps the Renderer in a module-level cache keyed by (token, options, device), the
latest few scenes only; OpenCL contexts never cross a process boundary.

The client merges passes in float64 *in sample order* (ClusterExecutor, the pass loop's
executor here): passes that complete early are held until every earlier pass has been
merged, so the image is bit for bit the single-process render's with the same seed and
spp, whatever the number of workers, the order in which passes finish, or a worker lost
mid-render (its pass is computed again elsewhere: the scheduler reschedules the tasks of a
lost worker, and a pass that ends in an error or in `KilledWorker` is resubmitted by the
client, up to `resubmits` times).

Each worker gets its own PoCL kernel cache (POCL_CACHE_DIR, a fresh temporary folder) and
a cap on PoCL's threads (POCL_MAX_PTHREAD_COUNT and POCL_CPU_MAX_CU_NUM = the worker's
threads), both set by a WorkerPlugin before the worker first touches OpenCL.

    with open_cluster("local:2") as client:
        result = render_distributed(scene, options, client, spp=64, seed=0)

`--cluster local[:N]` on the command line starts an embedded LocalCluster of N worker
processes (default 2, one thread each); `--cluster tcp://host:port` uses a running
scheduler.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import platform
import shutil
import tempfile
import threading
import time
from dataclasses import dataclass

import numpy as np

from manylights.renderer.accumulate import Accumulator
from manylights.errors import ManylightsError
from manylights.renderer.options import RenderOptions
from manylights.renderer.passes import PassResult, default_pass_size
from manylights.renderer.passloop import Sink, check_spp, run_passes, start_accumulator
from manylights.renderer.progress import Progress

DEFAULT_LOCAL_WORKERS = 2
# Passes in flight at once per worker: enough to keep every worker fed while results travel,
# few enough that finished passes waiting to be merged do not pile up in memory.
PASSES_IN_FLIGHT_PER_WORKER = 2


def _require_distributed():
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ManylightsError("--cluster needs Dask: pip install 'manylights[dask]' "
                              "(dask[distributed])") from None
    return distributed


def parse_cluster(spec: str) -> tuple[str, object]:
    """'local' or 'local:N' -> ('local', N); 'tcp://host:port' (or tls://, ...) -> ('address',
    spec)."""
    s = (spec or "").strip()
    if s == "local" or s.startswith("local:"):
        n = s[6:] if s.startswith("local:") else str(DEFAULT_LOCAL_WORKERS)
        try:
            n = int(n)
        except ValueError:
            n = 0
        if n < 1:
            raise ManylightsError(f"--cluster local:N needs N >= 1 workers (got '{spec}')")
        return "local", n
    if "://" in s and s.split("://", 1)[1]:
        return "address", s
    raise ManylightsError(f"--cluster expects local, local:N or a scheduler address such as "
                          f"tcp://host:8786 (got '{spec}')")


# --- on the workers ---------------------------------------------------------------------------

def _pocl_environment(threads: int, cache_dir: str) -> dict[str, str]:
    t = str(max(1, int(threads)))
    return {"POCL_CACHE_DIR": cache_dir, "POCL_MAX_PTHREAD_COUNT": t, "POCL_CPU_MAX_CU_NUM": t}


try:
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPluginBase
except ImportError:  # Dask is optional: only --cluster needs it
    _WorkerPluginBase = object

_WORKER_CACHE_DIR = None


class PoclWorkerPlugin(_WorkerPluginBase):
    """A PoCL cache folder of the worker's own and a PoCL thread cap, set in the worker process
    before it first uses OpenCL (workers import pyopencl only in their first pass). The folder
    is made once per worker process and removed when the process exits."""

    name = "manylights-pocl"

    def __init__(self, threads: int = 1, cache_root: str | None = None,
                 ignore_sigint: bool = False):
        self.threads = threads
        self.cache_root = cache_root
        self.ignore_sigint = ignore_sigint

    def setup(self, worker=None):
        global _WORKER_CACHE_DIR
        if self.ignore_sigint:  # local workers share the terminal: Ctrl-C is the client's
            _ignore_sigint()
        if _WORKER_CACHE_DIR is None:  # a second registration keeps the first's folder
            import atexit
            root = self.cache_root or tempfile.gettempdir()
            os.makedirs(root, exist_ok=True)
            tag = "".join(ch if ch.isalnum() else "_" for ch in str(getattr(worker, "name", "w")))
            _WORKER_CACHE_DIR = tempfile.mkdtemp(prefix=f"manylights-pocl-{tag}-", dir=root)
            atexit.register(shutil.rmtree, _WORKER_CACHE_DIR, True)
        os.environ.update(_pocl_environment(self.threads, _WORKER_CACHE_DIR))


def _ignore_sigint():
    import signal
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread
        pass


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while worker processes are started, so that they inherit that (an
    ignored signal stays ignored across exec, and Python then leaves it so): a Ctrl-C in the
    terminal reaches the whole process group, and must stop the render, not kill workers."""
    import signal
    try:
        old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


_RENDERERS: dict = {}
WORKER_SCENES_KEPT = 4   # scenes whose Renderers a worker keeps (a long-lived cluster)
_LOCK = threading.Lock()


def _worker_renderer(scene_bytes: bytes, token: str, options: RenderOptions,
                     device: str | None):
    """This worker's Renderer for (scene, options, device), built on first use."""
    key = (token, options, device)
    with _LOCK:
        r = _RENDERERS.get(key)
        if r is None:
            from manylights.renderer.passes import DeviceScene, Renderer
            # One DeviceScene per (scene, device), shared by the option sets of one scene.
            ds = next((v.device_scene for (t, _, d), v in _RENDERERS.items()
                       if t == token and d == device), None)
            if ds is None:
                ds = DeviceScene(pickle.loads(scene_bytes), device)
            r = Renderer(ds.scene, options, device, device_scene=ds)
            tokens = list(dict.fromkeys(t for t, _, _ in _RENDERERS))
            for old in tokens[:max(0, len(tokens) - WORKER_SCENES_KEPT + 1)]:
                if old != token:
                    for k in [k for k in _RENDERERS if k[0] == old]:
                        del _RENDERERS[k]
            _RENDERERS[key] = r
        return r


def render_pass_task(scene_bytes: bytes, token: str, options: RenderOptions,
                     device: str | None, seed: int, sample0: int, count: int,
                     pixels: np.ndarray | None = None, ranges: np.ndarray | None = None,
                     learned: dict | None = None, learned_token: str | None = None) -> dict:
    """One pass on this worker: samples sample0 .. sample0 + count - 1 of `pixels` (default:
    every pixel; with `ranges`, as Renderer.run_pass). `scene_bytes` (the pickled Scene) is
    unpickled only when this worker has no Renderer for `token` yet. `learned`: a learning
    estimator's state after the learning window, taken up once per render (`learned_token`)."""
    t0 = time.perf_counter()
    r = _worker_renderer(scene_bytes, token, options, device)
    if learned is not None:
        with _LOCK:
            if getattr(r, "cluster_learned_token", None) != learned_token:
                r.resume_learning(learned)
                r.cluster_learned_token = learned_token
    setup = time.perf_counter() - t0
    res = r.run_pass(seed, sample0, count, pixels, ranges=ranges)
    return {
        "sample0": sample0, "count": count, "samples": res.samples,
        "shadow_rays": res.shadow_rays, "dropped": res.dropped, "counters": res.counters,
        "kernel_seconds": res.kernel_seconds, "task_seconds": time.perf_counter() - t0,
        "setup_seconds": setup,
        "compile_seconds": r.compile_seconds, "bvh_seconds": r.bvh_seconds,
        "device": str(r.device_info), "device_version": r.device_info.version,
        "host": platform.node(), "pid": os.getpid(),
    }


def _warm_task(scene_bytes, token, options, device) -> dict:
    r = _worker_renderer(scene_bytes, token, options, device)
    return {"device": str(r.device_info), "compile_seconds": r.compile_seconds,
            "pocl_cache_dir": os.environ.get("POCL_CACHE_DIR"), "pid": os.getpid(),
            "pocl_threads": os.environ.get("POCL_MAX_PTHREAD_COUNT")}


# --- on the client ----------------------------------------------------------------------------

@contextlib.contextmanager
def open_cluster(spec: str, threads_per_worker: int = 1, pocl_cache_root: str | None = None,
                 **local_kwargs):
    """A connected `distributed.Client` for `spec` ('local[:N]' or a scheduler address), with
    the PoCL worker plugin registered; an embedded LocalCluster is closed on exit."""
    _require_distributed()
    from distributed import Client, LocalCluster
    kind, arg = parse_cluster(spec)
    cluster = None
    try:
        if kind == "local":
            kw = dict(n_workers=arg, processes=True, threads_per_worker=threads_per_worker,
                      dashboard_address=None)
            kw.update(local_kwargs)
            with _sigint_ignored():
                cluster = LocalCluster(**kw)
            client = Client(cluster)
        else:
            try:
                client = Client(arg, timeout="20s")
            except OSError as e:
                raise ManylightsError(f"--cluster {arg}: cannot reach the scheduler ({e})") from None
        try:
            register_plugin(client, threads_per_worker, pocl_cache_root,
                            ignore_sigint=kind == "local")
            yield client
        finally:
            client.close()
    finally:
        if cluster is not None:
            cluster.close()


def register_plugin(client, threads_per_worker: int = 1, cache_root: str | None = None,
                    ignore_sigint: bool = False):
    """Register the PoCL worker plugin: on every worker now and on every worker that joins
    (a restarted one included)."""
    client.register_plugin(PoclWorkerPlugin(threads_per_worker, cache_root, ignore_sigint),
                           name=PoclWorkerPlugin.name)


def scene_pickle(scene) -> tuple[bytes, str]:
    """The pickled scene and its token (a hash of the pickle)."""
    b = pickle.dumps(scene, protocol=pickle.HIGHEST_PROTOCOL)
    return b, hashlib.sha256(b).hexdigest()[:24]


@dataclass(frozen=True, eq=False)
class ClusterRenderer:
    """What a pass renders with on a cluster, in place of a Renderer: each worker builds its
    own (see _worker_renderer) from the pickled scene (`token`: a hash of it), the options
    and the device; a learning estimator's state after its learning window (`learned`, a
    future of the cluster's copy, and `learned_token`, a hash of it) with it."""
    scene_bytes: bytes
    token: str
    options: RenderOptions
    device: str | None
    learned: object = None
    learned_token: str | None = None


class ClusterExecutor:
    """The pass loop's executor on a Dask cluster: it pulls passes, keeps `window` of them in
    flight on the workers, merges them into their sinks in the order pulled (holding those
    that finish early) and yields them so. A pass that ends in an error (a ManylightsError
    aside) or in `KilledWorker` is submitted again, up to `resubmits` times; `retries` are
    the scheduler's own. When the loop stops pulling, the passes in flight are still merged.
    `on_pass(info)` is called after each pass is merged. What it saw of the workers is kept
    for the run record."""

    def __init__(self, client, *, window: int, retries: int = 1, resubmits: int = 3,
                 on_pass=None, name: str = "manylights"):
        self.client, self.window, self.retries, self.resubmits = client, window, retries, resubmits
        self.on_pass, self.name = on_pass, name
        self.first: dict | None = None      # the first merged pass's worker record
        self.workers_seen: set = set()      # (host, pid) of the processes that rendered passes
        self.resubmitted = 0
        self.merged = 0

    def __call__(self, pull):
        from distributed import as_completed
        client, window = self.client, self.window
        passes, attempts, index = [], {}, {}
        ac = as_completed()
        exhausted = False

        def submit(i):
            p, r = passes[i], passes[i].renderer
            attempts[i] = attempts.get(i, 0) + 1
            f = client.submit(render_pass_task, r.scene_bytes, r.token, r.options, r.device,
                              p.seed, p.sample0, p.count, p.pixels, p.ranges,
                              r.learned, r.learned_token,
                              key=f"{self.name}-pass{i}-try{attempts[i]}",
                              retries=self.retries, pure=False)
            index[f.key] = i
            ac.add(f)

        def top_up():
            # Keep `window` passes in flight; finished passes waiting for an earlier one count
            # too, up to another window, so a slow pass cannot make them pile up unbounded.
            nonlocal exhausted
            while (not exhausted and len(index) < window
                   and len(passes) < self.merged + 2 * window):
                p = pull()
                if p is None:
                    exhausted = True
                    break
                passes.append(p)
                submit(len(passes) - 1)

        held: dict[int, dict] = {}
        try:
            top_up()
            for f in ac:
                i = index.pop(f.key)
                try:
                    out = f.result()
                except Exception as e:  # noqa: BLE001 - KilledWorker, a lost connection, ...
                    if isinstance(e, ManylightsError) or attempts[i] > self.resubmits:
                        raise
                    self.resubmitted += 1
                    submit(i)
                    continue
                finally:
                    f.release()
                held[i] = out
                while self.merged in held:
                    out = held.pop(self.merged)
                    p = passes[self.merged]
                    p.sink.merge(p, out["samples"])
                    self.first = self.first or out
                    self.workers_seen.add((out["host"], out["pid"]))
                    self.merged += 1
                    if self.on_pass is not None:
                        self.on_pass(dict(out, samples=None, index=self.merged - 1))
                    yield p, PassResult(np.zeros((0, p.num_items, 3), np.float32),
                                        out["shadow_rays"], out["kernel_seconds"],
                                        out["dropped"], out["counters"]), out["task_seconds"]
                top_up()
                if exhausted and self.merged == len(passes):
                    break
        finally:
            for f in list(ac.futures):
                f.cancel()
            ac.clear()


def render_distributed(scene, options: RenderOptions | str = "uniform", client=None,
                       spp: int | None = None, seed: int = 0, pass_size: int | None = None,
                       device: str | None = None, progress: bool = False, should_stop=None,
                       cluster: str | None = None, retries: int = 1, resubmits: int = 3,
                       in_flight: int | None = None, on_pass=None,
                       accumulator: Accumulator | None = None, start_sample: int = 0):
    """Render as render.render() does, with the passes computed on a Dask cluster.

    Give a connected `client`, or `cluster` ('local[:N]', 'tcp://host:port') to open one for
    this render. `device` picks the OpenCL device on every worker (a substring of
    'platform: name'). `on_pass(info)` is called on the client after each pass is merged.
    `should_stop()`: as render()'s; the passes already submitted are merged first.
    Resuming, as render(): `accumulator` holds samples 0 .. start_sample - 1 of every pixel.
    Returns a RenderResult equal bit for bit to render(scene, options, spp, seed)'s."""
    from manylights.renderer.loop import plain_passes, plain_result
    from manylights.renderer.program import render_program_spec
    from manylights.lights import registry
    if client is None:
        if cluster is None:
            raise ManylightsError("render_distributed needs a client or a cluster")
        with open_cluster(cluster) as c:
            return render_distributed(scene, options, c, spp=spp, seed=seed,
                                      pass_size=pass_size, device=device, progress=progress,
                                      should_stop=should_stop, retries=retries,
                                      resubmits=resubmits, in_flight=in_flight, on_pass=on_pass,
                                      accumulator=accumulator, start_sample=start_sample)

    wall0 = time.perf_counter()
    if isinstance(options, str):
        options = RenderOptions(estimator=options)
    options = options.validate()
    spp = check_spp(scene.sensor.spp if spp is None else spp)
    k = int(pass_size or default_pass_size(scene, options))
    start_sample = first_sample = int(start_sample)
    acc = start_accumulator(scene.sensor.width * scene.sensor.height, spp, accumulator,
                            start_sample)
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    scene_bytes, token = scene_pickle(scene)
    learned = learned_token = window = None
    window_seconds = 0.0
    if registry.get(options.estimator).learns:
        # A learning estimator's tables at each sample come from every pixel's samples before
        # it, which no one worker sees: the learning window is rendered here, in order, and
        # the workers render the rest with the state it ends in (tables and counts), so
        # that the image is the local render's bit for bit.
        from manylights.constants import LEARNED_UNTIL
        from manylights.renderer.loop import render
        window_end = min(spp, LEARNED_UNTIL)
        if start_sample < window_end:
            t0 = time.perf_counter()
            window = render(scene, options, spp=window_end, seed=seed, pass_size=k,
                            device=device, accumulator=acc, start_sample=start_sample)
            window_seconds = time.perf_counter() - t0
            start_sample = window_end
        elif acc.learned is None:
            raise ManylightsError(f"{options.estimator} cannot resume without its learned "
                                  "state (the partial render's resume file keeps it)")
        learned_token = hashlib.blake2b(b"".join(
            np.ascontiguousarray(acc.learned[k_]).tobytes() for k_ in sorted(acc.learned)),
            digest_size=16).hexdigest()
        learned = client.scatter(acc.learned, broadcast=True)
    executor = ClusterExecutor(
        client, window=in_flight or max(2, PASSES_IN_FLIGHT_PER_WORKER * n_workers),
        retries=retries, resubmits=resubmits, on_pass=on_pass,
        name=f"manylights-{token[:8]}-{seed}-{os.getpid()}-{time.monotonic_ns()}")
    program = ClusterRenderer(scene_bytes, token, options, device, learned, learned_token)
    bar = Progress(spp, enabled=progress)
    out = run_passes(plain_passes(program, Sink(acc), seed, start_sample, spp, k),
                     executor=executor, bar=bar, bar_at=start_sample,
                     bar_step=lambda p: p.count, should_stop=should_stop)
    bar.close()
    first = executor.first or {}
    result = plain_result(scene, render_program_spec(scene, options), options, acc, out,
                          seed=seed, spp=spp, start_sample=first_sample, pass_size=k,
                          wall=time.perf_counter() - wall0,
                          compile_seconds=first.get("compile_seconds", 0.0),
                          bvh_seconds=first.get("bvh_seconds", 0.0),
                          device=first.get("device", ""),
                          device_version=first.get("device_version", ""))
    result.metadata.update({
        "cluster": client.scheduler_info().get("address", ""),
        "cluster_workers": n_workers,
        "cluster_processes_used": len(executor.workers_seen),
        "passes": executor.merged,
        "passes_resubmitted": executor.resubmitted,
    })
    if learned is not None:
        result.metadata["learned_window_seconds"] = window_seconds
        if window is not None:      # the window's own counts belong to the render's record
            for key in ("kernel_seconds", "shadow_rays", "shadow_rays_blocked"):
                if key in window.metadata and key in result.metadata:
                    result.metadata[key] += window.metadata[key]
    return result


def warm_up(client, scene, options: RenderOptions | str = "uniform",
            device: str | None = None) -> list[dict]:
    """Build the Renderer on every worker now (context, program, buffers), e.g. before timing."""
    if isinstance(options, str):
        options = RenderOptions(estimator=options)
    options = options.validate()
    scene_bytes, token = scene_pickle(scene)
    workers = list(client.scheduler_info()["workers"])
    futs = [client.submit(_warm_task, scene_bytes, token, options, device, workers=[a],
                          allow_other_workers=False, pure=False) for a in workers]
    return client.gather(futs)
