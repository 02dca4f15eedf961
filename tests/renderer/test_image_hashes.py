"""Images are bit for bit what they were when these hashes were taken: a guard for changes
that must not change a pixel (reorganising code, generating what was mirrored by hand).

Every estimator on every shipped scene (2 spp, direct lighting), the path integrator, MIS
off, several shadow rays, and the selective and adaptive renderers (not the variance plan:
its allocation uses measured seconds per sample, so its images differ from run to run). The hashes are of the
float64 mean, variance of the mean and sample counts. They hold on the device they were
taken on (its name is stored with them); on another device the float32 kernels may round
differently, and the test then compares each image's per-channel sums to 1e-5 instead.

Regenerate (only when a change is meant to change images, and say so in its commit):
    python tests/test_image_hashes.py --update
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
DATA = ROOT / "tests" / "data" / "image_hashes.json"

SCENES = ("cornell-1", "cornell-36", "many-1000")
ESTIMATORS = ("all", "uniform", "power", "contribution", "contribution-cdf", "tree",
              "ris", "ris:tree", "learned")


def _cases():
    cases = {}
    for s in SCENES:
        for e in ESTIMATORS:
            cases[f"{s}/{e}"] = dict(scene=s, estimator=e)
    for e in ("uniform", "power", "tree", "learned"):
        cases[f"cornell-36/{e}/path"] = dict(scene="cornell-36", estimator=e, integrator="path",
                                             max_depth=4)
    cases["cornell-36/tree/nomis"] = dict(scene="cornell-36", estimator="tree", mis=False)
    cases["many-1000/power/shadow3"] = dict(scene="many-1000", estimator="power", shadow_rays=3)
    cases["cornell-36/selective/half-red"] = dict(scene="cornell-36", plan="half-red")
    cases["cornell-36/adaptive"] = dict(scene="cornell-36", adaptive=0.05, spp=8)
    return cases


CASES = _cases()


def render_case(case: dict):
    from manylights.renderer.options import RenderOptions
    from manylights.renderer.loop import render
    from manylights.selective.render import render_adaptive, render_selective
    from manylights.scene.mitsuba_xml import load_scene

    scene = load_scene(ROOT / "scenes" / f"{case['scene']}.xml")
    est = case.get("estimator", "uniform")
    kw = {}
    if est == "ris:tree":
        est, kw["ris_source"] = "ris", "tree"
    for k in ("integrator", "max_depth", "mis", "shadow_rays"):
        if k in case:
            kw[k] = case[k]
    options = RenderOptions(estimator=est, **kw)
    spp = case.get("spp", 2)
    if "plan" in case:
        return render_selective(scene, ROOT / "scenes" / "plans" / f"{case['plan']}.toml",
                                spp=spp, options=options, seed=3)
    if "adaptive" in case:
        return render_adaptive(scene, case["adaptive"], options, pilot_spp=2, max_spp=spp,
                               seed=3)
    return render(scene, options, spp=spp, seed=3)


def fingerprint(result) -> tuple[str, list[float]]:
    h = hashlib.sha256()
    for a in (result.mean, result.variance, result.samples):
        h.update(np.ascontiguousarray(a, np.float64).tobytes())
    sums = [float(x) for x in result.mean.reshape(-1, 3).sum(axis=0)]
    return h.hexdigest(), sums


def _device() -> str:
    from manylights.renderer.device import get_context
    return str(get_context(None)[2])


@pytest.fixture(scope="module")
def recorded():
    return json.loads(DATA.read_text())


@pytest.mark.parametrize("name", sorted(CASES))
def test_image_unchanged(name, recorded):
    digest, sums = fingerprint(render_case(CASES[name]))
    want = recorded["images"][name]
    if _device() == recorded["device"]:
        assert digest == want["sha256"], f"{name}: image changed"
    else:
        np.testing.assert_allclose(sums, want["channel_sums"], rtol=1e-5, atol=1e-9)


def test_every_case_recorded(recorded):
    assert sorted(recorded["images"]) == sorted(CASES)


if __name__ == "__main__":
    if sys.argv[1:] != ["--update"]:
        sys.exit(__doc__)
    sys.path.insert(0, str(ROOT))
    images = {}
    for name in sorted(CASES):
        digest, sums = fingerprint(render_case(CASES[name]))
        images[name] = {"sha256": digest, "channel_sums": sums}
        print(name, digest[:16], file=sys.stderr)
    DATA.write_text(json.dumps({"device": _device(), "images": images}, indent=1) + "\n")
