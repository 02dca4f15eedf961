"""The analysis half of the Python face: manylights.compare and manylights.variance, thin
layers over manylights.analysis (compare, summary, compare_files; variance) that return
their tables and maps as data and write files only when given a folder."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manylights.api import _as_scene, options as make_options
from manylights.errors import ManylightsError


@dataclass
class Comparison:
    """Error against time of several estimators: `summary` (per estimator, ranked: time to
    the target relMSE with its interval, slope, set-up), `points` (per estimator and budget:
    means over the runs with 95 % intervals), `rows` (one per render), `equal_time`, the
    `reference` used, `warnings`, `record` (what results.json holds) and `files` written
    (None unless asked). `measured` is analysis.compare's Comparison (images included)."""
    summary: list[dict]
    points: list[dict]
    rows: list[dict]
    equal_time: dict
    reference: object
    warnings: list[str]
    record: dict
    measured: object = field(repr=False)
    files: list[str] | None = None

    def table(self) -> str:
        """The ranked table in Markdown (what `manylights compare` prints)."""
        from manylights.analysis import report
        return report.ranked_table_markdown(self.record)

    _repr_markdown_ = table


def compare(scene, /, estimators=("power", "tree"), budgets=(1, 2, 4, 8, 16), *,
            runs: int = 4, time: bool = False, target: float = 0.01, seed: int = 0,
            reference=None, reference_spp: int | None = None, output=None,
            exposure: float = 0.0, crop=None, device: str | None = None,
            pass_size: int | None = None, **option_keywords) -> Comparison:
    """`manylights compare` as a function: render every estimator (a name or a variant text
    such as 'ris:candidates=4'; a list or a comma-separated string) `runs` times at every
    budget (spp, or wall seconds with `time`) and measure it against `reference` (an EXR
    file; default: rendered with the `all` estimator at `reference_spp`, by default 4x the
    largest spp budget and at least 64). Option keywords (integrator, mis, ...) are shared
    by every estimator. With `output` (a folder) the command's files are written there;
    `crop` is (x, y, w, h) of its crops figure."""
    from manylights.analysis import compare as cmp
    from manylights.analysis import compare_files, summary
    from manylights.analysis.variants import parse_variants
    from manylights.renderer.passes import DeviceScene

    scene = _as_scene(scene)
    scene_path = scene.path or "<memory>"
    if isinstance(estimators, str):
        estimators = estimators.split(",")
    if reference is not None and reference_spp is not None:
        raise ManylightsError("give reference or reference_spp, not both")
    if not (target > 0 and np.isfinite(target)):
        raise ManylightsError(f"target must be a positive relMSE (got {target})")
    base = make_options("uniform", **option_keywords)
    variants = parse_variants(",".join(estimators), base)
    budgets = cmp._check_budgets(budgets, time)   # checked before the reference is rendered
    if not (isinstance(runs, int) and 1 <= runs <= 1000):
        raise ManylightsError(f"runs must be a whole number in 1..1000 (got {runs})")
    seeds = cmp.assign_seeds([v.label for v in variants], budgets, runs, seed)
    ref_seed = seed + len(seeds)
    if ref_seed >= cmp.SEED_LIMIT:
        raise ManylightsError("seed is too large: every render's seed must fit in 32 bits")
    w, h = scene.sensor.width, scene.sensor.height
    warnings = []
    ds = DeviceScene(scene, device)
    if reference is not None:
        ref = cmp.load_reference(reference, w, h)
        if ref.seed is not None and ref.seed in seeds.values():
            warnings.append(f"the reference's seed {ref.seed} is also a render's seed")
    else:
        spp = reference_spp or (64 if time else max(64, 4 * int(max(budgets))))
        ref = cmp.render_reference(scene, spp, ref_seed, base, device, pass_size,
                                   renderer=ds.renderer(base.with_(estimator="all")))
    measured = cmp.run_comparison(scene, variants, budgets, ref, runs=runs, options=base,
                                  time_budget=time, seed=seed, pass_size=pass_size,
                                  exposure=exposure, device_scene=ds)
    tabs = summary.tables(measured, target)
    warnings += compare_files.warnings_for(measured, ref, w, h)
    record = compare_files.make_record(measured, tabs, ref, scene_path=scene_path,
                                       scene=scene, options=base, target=target, seed=seed,
                                       warnings=warnings)
    files = None
    if output is not None:
        out = Path(output)
        out.mkdir(parents=True, exist_ok=True)
        record = compare_files.write_comparison(out, measured, tabs, ref, record,
                                                scene_name=Path(scene_path).name,
                                                exposure=exposure, crop=crop)
        files = record["files"]
    return Comparison(tabs["summary"], tabs["points"], measured.rows, tabs["equal_time"], ref,
                      warnings, record, measured, files)


@dataclass
class VarianceMaps:
    """Per-pixel variance maps of one estimator: `mean`, `variance` (of the pixel mean, from
    the first render's sum and sum of squares) and `relvar` (variance / (mean^2 + 0.01)),
    (H, W, 3) each; with runs >= 2 also `across` (the across-runs variance of the mean) and
    `ratio` (across / estimated). `summary` holds the numbers variance.json reports
    (expected relMSE, the ratio check), `seeds` the renders' seeds, `study` everything
    analysis.variance.render_variance_study returned."""
    mean: np.ndarray
    variance: np.ndarray
    relvar: np.ndarray
    summary: dict
    seeds: list[int]
    across: np.ndarray | None = None
    ratio: np.ndarray | None = None
    study: dict = field(default_factory=dict, repr=False)


def variance(scene, /, estimator: str = "tree", spp: int = 16, runs: int = 1, seed: int = 0,
             *, device: str | None = None, pass_size: int | None = None,
             **option_keywords) -> VarianceMaps:
    """`manylights variance` as a function: `runs` renders (seeds seed, seed + 1, ...) of
    `spp` samples and their variance maps, as arrays (option keywords as render's)."""
    from manylights.analysis import variance as var
    opts = make_options(estimator, **option_keywords)
    study = var.render_variance_study(_as_scene(scene), opts, spp, runs, seed, device,
                                      pass_size)
    return VarianceMaps(study["mean"], study["variance"], study["relvar"], study["summary"],
                        study["seeds"], study.get("across"), study.get("ratio"), study)
