"""The pass loop (manylights.renderer.passloop) on PoCL: passes merged in the order given
whatever order an executor renders them in, interruption, and the checks it makes."""

from pathlib import Path

import numpy as np
import pytest

from manylights.errors import ManylightsError
from manylights.renderer.accumulate import Accumulator
from manylights.renderer.loop import plain_passes, render
from manylights.renderer.passes import Renderer
from manylights.renderer.passloop import Pass, Sink, Tally, run_passes
from manylights.scene.mitsuba_xml import load_scene

CORNELL = Path(__file__).resolve().parents[2] / "scenes" / "cornell-36.xml"


@pytest.fixture(scope="module")
def renderer():
    scene = load_scene(CORNELL)
    scene.sensor.width, scene.sensor.height = 16, 12
    return Renderer(scene, "power")


RENDERED = []


def reversed_executor(pull):
    """An executor as a cluster may behave: every pass rendered first, the last first, then
    merged and yielded in the order pulled."""
    passes = []
    while (p := pull()) is not None:
        passes.append(p)
    results = {}
    for p in reversed(passes):
        results[id(p)] = p.renderer.run_pass(p.seed, p.sample0, p.count, p.pixels, p.ranges)
        RENDERED.append(p.sample0)
    for p in passes:
        res = results[id(p)]
        p.sink.merge(p, res.samples)
        yield p, res, 0.0


def test_passes_rendered_out_of_order_merge_in_sample_order(renderer):
    ref = render(renderer.scene, spp=9, seed=4, pass_size=9, renderer=renderer)
    acc = Accumulator(renderer.num_pixels)
    RENDERED.clear()
    out = run_passes(plain_passes(renderer, Sink(acc), 4, 0, 9, 2), executor=reversed_executor)
    assert RENDERED == [8, 6, 4, 2, 0]
    assert not out.partial and out.tally.passes == 5 and out.tally.end == 9
    assert out.tally.samples == 9 * renderer.num_pixels
    assert out.tally.shadow_rays == ref.metadata["shadow_rays"]
    h, w = renderer.height, renderer.width
    assert np.array_equal(acc.mean().reshape(h, w, 3), ref.mean)
    assert np.array_equal(acc.variance_of_mean().reshape(h, w, 3), ref.variance)


def test_should_stop_ends_the_loop_partial_only_with_passes_left(renderer):
    acc = Accumulator(renderer.num_pixels)
    calls = []
    out = run_passes(plain_passes(renderer, Sink(acc, renderer), 1, 0, 6, 2),
                     should_stop=lambda: calls.append(1) or len(calls) >= 2)
    assert out.partial and out.tally.end == 4 and np.all(acc.count == 4)
    ref = render(renderer.scene, spp=4, seed=1, renderer=renderer)
    assert np.array_equal(acc.mean(), ref.mean.reshape(-1, 3))
    # A stop asked for after the last pass leaves nothing undone.
    acc = Accumulator(renderer.num_pixels)
    out = run_passes(plain_passes(renderer, Sink(acc), 1, 0, 4, 2), should_stop=lambda: True)
    assert out.partial and out.tally.end == 2
    out = run_passes(plain_passes(renderer, Sink(Accumulator(renderer.num_pixels)), 1, 0, 2, 2),
                     should_stop=lambda: True)
    assert not out.partial and out.tally.end == 2


def test_a_jobs_passes_out_of_sample_order_are_refused_before_they_run(renderer):
    acc = Accumulator(renderer.num_pixels)
    sink, job = Sink(acc), Tally()
    schedule = [Pass(renderer, 0, 2, 2, sink, tally=job), Pass(renderer, 0, 0, 2, sink, tally=job)]
    with pytest.raises(ManylightsError, match="out of sample order"):
        run_passes(schedule)
    assert np.all(acc.count == 2)        # the first pass ran, the second did not
    # Two jobs (a selective render's regions) each have their own order.
    other = Tally()
    run_passes([Pass(renderer, 0, 2, 2, Sink(Accumulator(renderer.num_pixels)), tally=other),
                Pass(renderer, 0, 0, 2, Sink(Accumulator(renderer.num_pixels)), tally=Tally())])
    assert other.passes == 1


@pytest.mark.parametrize("seed, sample0", [(2**32, 0), (0, 2**32 - 1), (-1, 0)])
def test_indices_past_32_bits_are_refused(renderer, seed, sample0):
    acc = Accumulator(renderer.num_pixels)
    with pytest.raises(ManylightsError, match="32 bits"):
        run_passes([Pass(renderer, seed, sample0, 2, Sink(acc))])
    assert not acc.count.any()


def test_spp_bounds():
    with pytest.raises(ManylightsError, match="at least 1"):
        render(load_scene(CORNELL), spp=0)
    with pytest.raises(ManylightsError, match="at most 2"):
        render(load_scene(CORNELL), spp=2**32 + 1)
