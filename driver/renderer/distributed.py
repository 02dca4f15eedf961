"""Rendering on a Dask cluster: passes farmed out to worker processes, merged in order.

A pass is (seed, first sample index, count); any process holding the scene can render any
pass (see render.py), so the client ships the Scene (numpy arrays and dataclasses: it
pickles; a scene changed after loading, e.g. a smaller film, goes as it is): every pass task
carries the pickled bytes (13 KB for cornell-36, 450 KB for many-1000, against 12 MB of
samples coming back from a 16-spp pass at 256x256) and a token (a hash of them), and a
worker unpickles them only on its first pass. A task that carries its data can be run by
any worker, a restarted one included, with no dependency to lose or to pin it to a worker.
Each worker builds its OpenCL context, program and scene buffers once, on its first pass,
and keeps the Renderer in a module-level cache keyed by (token, options, device), the
latest few scenes only; OpenCL contexts never cross a process boundary.

The client merges passes in float64 *in sample order*: passes that complete early are held
until every earlier pass has been merged, so the image is bit for bit the single-process
render's with the same seed and spp, whatever the number of workers, the order in which
passes finish, or a worker lost mid-render (its pass is computed again elsewhere: the
scheduler reschedules the tasks of a lost worker, and a pass that ends in an error or in
`KilledWorker` is resubmitted by the client, up to `resubmits` times).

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
from types import SimpleNamespace

from manylights.renderer.accumulate import Accumulator
from manylights.errors import ManylightsError
from manylights.renderer.options import RenderOptions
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
                     device: str | None, seed: int, sample0: int, count: int) -> dict:
    """One pass on this worker: samples sample0 .. sample0 + count - 1 of every pixel.
    `scene_bytes` (the pickled Scene) is unpickled only when this worker has no Renderer
    for `token` yet."""
    t0 = time.perf_counter()
    r = _worker_renderer(scene_bytes, token, options, device)
    setup = time.perf_counter() - t0
    res = r.run_pass(seed, sample0, count)
    return {
        "sample0": sample0, "count": count, "samples": res.samples,
        "shadow_rays": res.shadow_rays, "dropped": res.dropped,
        "kernel_seconds": res.kernel_seconds, "task_seconds": time.perf_counter() - t0, "setup_seconds": setup,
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


def _client_stub(scene, options: RenderOptions):
    """What the client needs of a Renderer without OpenCL: estimator, program spec, pass size."""
    from manylights.lights import registry as est
    from manylights.renderer.program import render_program_spec
    from manylights.renderer.passes import Renderer
    stub = SimpleNamespace(scene=scene, options=options, estimator=est.get(options.estimator),
                           spec=render_program_spec(scene, options),
                           num_pixels=scene.sensor.width * scene.sensor.height)
    stub.shadow_rays_per_sample = Renderer.shadow_rays_per_sample.fget(stub)
    stub.default_pass_size = lambda: Renderer.default_pass_size(stub)
    return stub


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
    Resuming, as render(): `accumulator` holds samples 0 .. start_sample - 1 of every pixel.
    Returns a RenderResult equal bit for bit to render(scene, options, spp, seed)'s."""
    from manylights.renderer.loop import RenderResult, run_record
    if client is None:
        if cluster is None:
            raise ManylightsError("render_distributed needs a client or a cluster")
        with open_cluster(cluster) as c:
            return render_distributed(scene, options, c, spp=spp, seed=seed,
                                      pass_size=pass_size, device=device, progress=progress,
                                      should_stop=should_stop, retries=retries,
                                      resubmits=resubmits, in_flight=in_flight, on_pass=on_pass,
                                      accumulator=accumulator, start_sample=start_sample)
    from distributed import as_completed

    wall0 = time.perf_counter()
    if isinstance(options, str):
        options = RenderOptions(estimator=options)
    options = options.validate()
    spp = scene.sensor.spp if spp is None else int(spp)
    if spp < 1:
        raise ManylightsError(f"spp must be at least 1 (got {spp})")
    if not (0 <= seed < 2**32 and spp <= 2**32):
        raise ManylightsError("seed and sample indices must fit in 32 bits")
    stub = _client_stub(scene, options)
    k = int(pass_size or stub.default_pass_size())
    w, h = scene.sensor.width, scene.sensor.height
    start_sample = int(start_sample)
    if accumulator is None:
        if start_sample != 0:
            raise ManylightsError("resuming at a sample index needs the accumulators")
        acc = Accumulator(w * h)
    else:
        acc = accumulator
        if acc.num_pixels != w * h or not 0 <= start_sample < spp:
            raise ManylightsError(f"cannot resume: {acc.num_pixels} pixels, next sample "
                                  f"{start_sample}, for a {w * h}-pixel render of {spp} spp")
    passes = [(s0, min(k, spp - s0)) for s0 in range(start_sample, spp, k)]
    n_workers = max(1, len(client.scheduler_info().get("workers", {})))
    window = in_flight or max(2, PASSES_IN_FLIGHT_PER_WORKER * n_workers)

    scene_bytes, token = scene_pickle(scene)
    run = f"manylights-{token[:8]}-{seed}-{os.getpid()}-{time.monotonic_ns()}"
    attempts = {}

    def submit(i):
        s0, c = passes[i]
        attempts[i] = attempts.get(i, 0) + 1
        return client.submit(render_pass_task, scene_bytes, token, options, device, seed, s0, c,
                             key=f"{run}-pass{i}-try{attempts[i]}", retries=retries, pure=False)

    bar = Progress(spp, enabled=progress)
    index = {}
    ac = as_completed()
    next_submit = 0
    while next_submit < min(window, len(passes)):
        f = submit(next_submit)
        index[f.key] = next_submit
        ac.add(f)
        next_submit += 1
    held: dict[int, dict] = {}
    merged = 0
    done = start_sample
    kernel_seconds = 0.0
    shadow_rays = 0
    dropped: dict[str, int] = {}
    first = None
    workers_seen = set()
    resubmitted = 0
    stopping = False
    try:
        for f in ac:
            i = index.pop(f.key)
            try:
                out = f.result()
            except Exception as e:  # noqa: BLE001 - KilledWorker, a lost connection, ...
                if isinstance(e, ManylightsError) or attempts[i] > resubmits:
                    raise
                resubmitted += 1
                g = submit(i)
                index[g.key] = i
                ac.add(g)
                continue
            finally:
                f.release()
            held[i] = out
            while merged in held:
                out = held.pop(merged)
                acc.add(out["samples"])
                kernel_seconds += out["kernel_seconds"]
                shadow_rays += out["shadow_rays"]
                for name, v in out["dropped"].items():
                    dropped[name] = dropped.get(name, 0) + v
                done += out["count"]
                first = first or out
                workers_seen.add((out["host"], out["pid"]))
                merged += 1
                bar.update(done, done * w * h / max(time.perf_counter() - wall0, 1e-9))
                if on_pass is not None:
                    on_pass(dict(out, samples=None, index=merged - 1))
            if merged == len(passes):
                break
            if not stopping and should_stop is not None and should_stop():
                # As Ctrl-C in a plain render: no new passes; those already submitted finish
                # and are merged (in order), then the render ends, marked partial.
                stopping = True
            if stopping:
                continue
            # Keep `window` passes in flight; finished passes waiting for an earlier one count
            # too, up to another window, so a slow pass cannot make them pile up unbounded.
            while (next_submit < len(passes) and len(index) < window
                   and next_submit < merged + 2 * window):
                g = submit(next_submit)
                index[g.key] = next_submit
                ac.add(g)
                next_submit += 1
    finally:
        for f in list(ac.futures):
            f.cancel()
        ac.clear()
    partial = merged < len(passes)
    wall = time.perf_counter() - wall0
    bar.close()
    spec = stub.spec
    meta = run_record(scene, spec, options, spp_done=done, spp_requested=spp, seed=seed,
                      pass_size=k, partial=partial, start_sample=start_sample, wall=wall,
                      kernel_seconds=kernel_seconds,
                      compile_seconds=first["compile_seconds"] if first else 0.0,
                      bvh_seconds=first["bvh_seconds"] if first else 0.0,
                      shadow_rays=shadow_rays, dropped=dropped, nonfinite=acc.nonfinite,
                      device=first["device"] if first else "",
                      device_version=first["device_version"] if first else "")
    meta.update({
        "cluster": client.scheduler_info().get("address", ""),
        "cluster_workers": n_workers,
        "cluster_processes_used": len(workers_seen),
        "passes": merged,
        "passes_resubmitted": resubmitted,
    })
    result = RenderResult(acc.mean().reshape(h, w, 3), acc.variance_of_mean().reshape(h, w, 3),
                          acc.count.reshape(h, w), meta)
    result.accumulator = acc  # for resuming a partial render, as render()'s result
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
