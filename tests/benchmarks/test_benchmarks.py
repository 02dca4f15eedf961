"""The benchmarks' own machinery: the ray kernels of cl/accel/trace_rays.cl against a numpy
brute-force tracer, the host-made ray batches, and run.py's quick mode of a cheap section.
No peer renderer is needed; nothing here is timed."""

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from manylights.accel.bvh import intersect_brute

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


def _module(name):
    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location(f"bench_{name}", BENCH / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod
    finally:
        sys.path.remove(str(BENCH))


@pytest.fixture(scope="module")
def rt():
    return _module("ray_throughput")


@pytest.fixture(scope="module")
def cornell(rt):
    return rt.load_cornell(24, 16)


def _random_rays(rt, scene, n, seed):
    """Rays from random points in the box (and from outside it) in random directions: hits
    on every wall and box, and misses through the open front."""
    rng = np.random.default_rng(seed)
    lo = scene.triangles.min(axis=(0, 1))
    hi = scene.triangles.max(axis=(0, 1))
    o = lo + rng.random((n, 3)) * (hi - lo) * np.array([1.0, 1.0, 1.6])  # some outside (+z)
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return rt.ray_records(o, d, 0.0, np.inf)


def test_closest_hit_kernel_matches_brute_force(rt, cornell):
    rays = np.concatenate([rt.camera_rays(cornell, 1, seed=3), _random_rays(rt, cornell, 400, 4)])
    ours = rt.PoclTracer(cornell)
    t, tri, seconds = ours.closest(ours.upload(rays))
    tb, trib = intersect_brute(cornell.triangles.astype(np.float32), rays["o"], rays["d"])
    hit, hitb = np.isfinite(t), np.isfinite(tb)
    assert seconds > 0
    assert 0.2 < hit.mean() < 0.95   # the batch has both hits and misses
    assert (hit == hitb).mean() >= 0.995
    both = hit & hitb
    assert np.allclose(t[both], tb[both], rtol=1e-4, atol=1e-6)
    assert (tri[both] == trib[both]).mean() >= 0.99
    assert (tri[~hit] == -1).all()


def test_occluded_kernel_matches_brute_force(rt, cornell):
    primary = rt.camera_rays(cornell, 2, seed=5)
    ours = rt.PoclTracer(cornell)
    t, tri, _ = ours.closest(ours.upload(primary))
    shadow = rt.shadow_rays(cornell, primary, t, tri, seed=6)
    # Segments between random points too, so that both answers are common.
    rng = np.random.default_rng(7)
    lo, hi = cornell.triangles.min(axis=(0, 1)), cornell.triangles.max(axis=(0, 1))
    a, b = lo + rng.random((300, 3)) * (hi - lo), lo + rng.random((300, 3)) * (hi - lo)
    dist = np.linalg.norm(b - a, axis=1)
    rays = np.concatenate([shadow, rt.ray_records(a, (b - a) / dist[:, None], 0.0, dist)])
    occ, _ = ours.occluded(ours.upload(rays))
    tb, _ = intersect_brute(cornell.triangles.astype(np.float32), rays["o"], rays["d"],
                            tmin=0.0, tmax=rays["tmax"].astype(np.float64))
    occb = np.isfinite(tb)
    assert 0.05 < occ.mean() < 0.95
    assert (occ == occb).mean() >= 0.995


def test_shadow_rays_end_short_of_the_lights(rt, cornell):
    """Every shadow ray stops before the light's surface and leaves the surface it starts on:
    traced against the lights' own triangles alone, none is blocked."""
    primary = rt.camera_rays(cornell, 1, seed=8)
    ours = rt.PoclTracer(cornell)
    t, tri, _ = ours.closest(ours.upload(primary))
    shadow = rt.shadow_rays(cornell, primary, t, tri, seed=9)
    assert shadow.size > 0.3 * primary.size
    assert (shadow["tmax"] > 0).all() and (shadow["tmin"] == 0).all()
    assert np.allclose(np.linalg.norm(shadow["d"], axis=1), 1, atol=1e-6)
    emitters = cornell.triangles[cornell.tri_light >= 0].astype(np.float32)
    tb, _ = intersect_brute(emitters, shadow["o"], shadow["d"], tmin=0.0,
                            tmax=shadow["tmax"].astype(np.float64))
    assert not np.isfinite(tb).any()


def test_mesh_scene_is_deterministic_and_closed_below(rt):
    a, b = rt.mesh_scene(2_000, 8, 6), rt.mesh_scene(2_000, 8, 6)
    assert np.array_equal(a.triangles, b.triangles)
    assert 2_000 <= a.num_triangles <= 2_200
    assert len(a.lights) == 16 and (a.tri_light >= 0).sum() == 32
    # Terrain normals face up, and the lights face down at it.
    v = a.triangles[:2 * 32 * 32]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    assert (n[:, 1] > 0).all()
    assert (a.lights.normal[:, 1] < 0).all()


def test_run_quick_writes_json_and_markdown(tmp_path):
    run = _module("run")
    rc = run.main(["--quick", "--only", "ray_throughput", "--ray-scenes", "cornell-36",
                   "--no-embree", "--no-one-thread", "-o", str(tmp_path)])
    assert rc == 0
    res = json.loads((tmp_path / "results.json").read_text())
    sec = res["sections"]["ray_throughput"]
    assert [r["rays"].split()[0] for r in sec["rows"]] == ["primary", "shadow"]
    for r in sec["rows"]:
        assert np.isfinite(r["ours M/s (kernel)"]) and r["ours M/s (kernel)"] > 0
    assert any("Embree" in u for u in sec["unavailable"])
    md = (tmp_path / "results.md").read_text()
    assert "Ray throughput" in md and "| cornell-36 |" in md


def test_run_names_missing_and_failing_sections(tmp_path, monkeypatch):
    run = _module("run")
    monkeypatch.setitem(run.SECTIONS, "missing", "no_such_benchmark_module")
    missing = run.run_section("missing", True, tmp_path, {})
    assert missing["status"] == "not available" and "not present" in missing["unavailable"][0]
    (tmp_path / "broken_bench.py").write_text("def run(quick):\n    raise ValueError('boom')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(run, "HERE", tmp_path)
    monkeypatch.setitem(run.SECTIONS, "broken", "broken_bench")
    broken = run.run_section("broken", True, tmp_path, {})
    assert broken["status"] == "failed" and "boom" in broken["unavailable"][0]
    assert broken["seconds"] >= 0 and "ValueError" in broken["traceback"]


def test_allocation_efficiency_orders_its_bounds():
    """The best per-pixel allocation bounds every other from below and the best 8-region
    one bounds uniform (1) from below (Cauchy-Schwarz, Jensen); a plan spends its budget."""
    ae = _module("allocation_efficiency")
    out = ae.main(["--size", "24", "--truth-spp", "64", "--budgets", "12", "24"])
    assert 0 < out["best_per_pixel"] <= out["true_regions"] <= 1.0
    for key, effs in out.items():
        if key.startswith("rounds_"):
            assert all(e >= out["best_per_pixel"] - 1e-12 for e in effs), key
