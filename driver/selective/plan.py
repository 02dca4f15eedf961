"""Plans: a region table (which estimator and budget each region of one image gets) and
where its region map comes from, and the plan file's TOML parser.

A plan's region table gives each id of a region map (manylights.selective.maps) its own
parameters (a `Region`): estimator, samples per pixel, integrator and maximum depth, shadow
rays, RIS candidates and source, MIS, seed offset — or a constant colour that is the pixel's
value with no rendering at all ("paint the left half red"). Its map is a `ShapesMap`, a
`MaskMap`, an explicit numpy array, or a `VarianceMap`: a pilot render's variance map (the
pilot itself, and the trial of estimator candidates that may precede it, are rendered by
manylights.selective.pilot; manylights.selective.allocation decides from them).

A plan is a TOML file (`load_plan`, manylights.selective.plan_file) or a `Plan` built in
Python; the TOML format is in the README ("Selective rendering") and in the commented plans
of scenes/plans/.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from manylights.errors import ManylightsError
from manylights.renderer.options import RenderOptions
from manylights.selective.maps import (MASK_MODES, MAX_REGION_ID, UNITS, Disc, MaskMap,
                                       ShapesMap, check_map, read_mask, shapes_map)

# A variance map's allocation rounds (VarianceMap.rounds): each round is one more set of
# launches and one more estimate of the image's variance.
MAX_ROUNDS = 8

# A region's estimator (or spp) chosen by the plan from a pilot: see VarianceMap.
AUTO = "auto"

# A candidate that stands for every estimator of the registry (with its other keys).
REGISTRY_CANDIDATES = "registry"

# How a variance map's decisions see the samples (VarianceMap.decisions).
DECISIONS = ("held-out", "own")

# Region keys that are RenderOptions fields (None: inherit).
OPTION_KEYS = ("estimator", "integrator", "max_depth", "mis", "shadow_rays", "candidates",
               "ris_source", "rr_depth")
# Keys a plan's [default] may give its regions.
_DEFAULT_KEYS = set(OPTION_KEYS) | {"spp"}


@dataclass(frozen=True)
class Region:
    """One row of a region table. A field left None inherits from the render's options (the
    CLI flags, or `options=` of render_selective) and `spp` from the render's spp (the
    scene's by default). `spp = "auto"` takes a share of the plan's `budget` (variance maps
    only); `estimator = "auto"` the best of the variance map's candidates on the region's
    trial pixels (see VarianceMap). With `color` set the region is not rendered: its pixels
    are that colour, with variance 0 and 0 samples."""
    id: int
    name: str | None = None
    estimator: str | None = None
    spp: int | str | None = None
    integrator: str | None = None
    max_depth: int | None = None
    mis: bool | None = None
    shadow_rays: int | None = None
    candidates: int | None = None
    ris_source: str | None = None
    rr_depth: int | None = None
    seed_offset: int = 0
    color: tuple[float, float, float] | None = None

    @property
    def constant(self) -> bool:
        return self.color is not None

    def options(self, base: RenderOptions | None = None) -> RenderOptions:
        """This region's RenderOptions: `base` with the fields this region sets."""
        base = base or RenderOptions()
        changes = {k: getattr(self, k) for k in OPTION_KEYS if getattr(self, k) is not None}
        return replace(base, **changes).validate()


@dataclass(frozen=True)
class VarianceMap:
    """A pilot of `pilot_spp` samples per pixel, its relative variance of the mean smoothed
    by a (2 smooth + 1)^2 box, cut at these quantiles into len(quantiles) + 1 regions, 0 the
    lowest error.

    `estimators`: candidates for the regions whose estimator is "auto", each an estimator
    name or a dict of option keys ({"estimator": "ris", "candidates": 4}) over the plan's
    default options. Before the pilot, each candidate renders `pilot_spp` samples of one
    pixel in every `trial_stride` x `trial_stride` block (the trial); an auto region takes
    the candidate with the lowest relative variance x seconds per sample on its trial
    pixels. The pilot's estimator: `estimator` if set, else the trial's best over the whole
    image, else the plan's default.

    `rounds`: the budget of the regions whose spp is "auto" is spent in this many rounds, an
    equal share of what the pilot left each. After each round but the last, every pixel's
    relative variance is estimated again from all its samples (which a pilot of a few samples
    per pixel estimates poorly), and the next round's samples go to the pixels of each
    quantile of that estimate (smoothed with a radius one less than `smooth`, as each pixel
    now has more samples of its own, but at least 1 if `smooth` is) as sqrt(a / c). A pixel
    keeps its region and estimator: only its sample count changes.

    `decisions`: "held-out" (the default) decides every pixel's region and sample counts from
    its neighbours' samples, the pixel itself left out (maps.held_out_mean), and runs the
    trial on samples of its own (another seed) that the image does not use; so a pixel's own
    samples do not decide how many samples it gets (manylights.selective.heldout says how
    far that holds after the first round), and its mean is unbiased.
    "own" is the scheme before it: the pilot's map and every later round from each pixel's
    own samples (smoothed with its neighbours'), biased low where rare bright samples decide
    (benchmarks/selective_benefit.py measures it); kept to measure that bias against.

    `trial_share`: the trial's seconds are at most this share of the budget (of
    budget_seconds, or of the budget's samples at the candidates' median probed cost),
    split evenly between the candidates; a costly candidate renders fewer trial pixels.

    `floor_share`: no "auto"-spp region gets fewer than this share of the budget per pixel
    (a defensive allocation): a pilot of a few samples misses the rare bright paths of a
    pixel (small or enclosed lights far off), calls it converged and would starve it; with a
    quarter of the budget everywhere, relMSE is at most 4x uniform's whatever the estimate
    (benchmarks/allocation_efficiency.py: on many-1000 it turns 1.6x uniform's samples at
    equal error into 0.86x, and it helps the Cornell scenes a little too)."""
    pilot_spp: int = 8
    estimator: str | None = None
    quantiles: tuple[float, ...] = (0.5, 0.9)
    smooth: int = 1
    estimators: tuple = ()
    trial_stride: int = 4
    rounds: int = 1
    floor_share: float = 0.25
    decisions: str = "held-out"
    trial_share: float = 0.1

    def __post_init__(self):
        # Candidates as sorted (key, value) tuples: hashable, and equal when equal as dicts.
        cands = tuple(tuple(sorted(({"estimator": c} if isinstance(c, str) else dict(c)).items()))
                      if isinstance(c, (str, dict)) else tuple(c) for c in self.estimators)
        object.__setattr__(self, "estimators", cands)
        object.__setattr__(self, "quantiles", tuple(self.quantiles))

    @property
    def num_regions(self) -> int:
        return len(self.quantiles) + 1

    @property
    def refine_smooth(self) -> int:
        """The smoothing radius of the rounds after the first."""
        return max(self.smooth - 1, min(self.smooth, 1))

    @property
    def held_out(self) -> bool:
        return self.decisions == "held-out"

    def candidates(self, base: RenderOptions) -> list[tuple[dict, RenderOptions]]:
        """Each candidate as (its keys, RenderOptions over `base`), in order, a candidate
        whose options an earlier one already has dropped; "registry" is every registered
        estimator with the entry's other keys, the cheapest per estimate first (the order
        breaks ties between candidates that score alike: allocation.choose_estimators)."""
        out = []
        for c in self.estimators:
            c = dict(c)
            names = (registry_order(replace(base, **{k: v for k, v in c.items()
                                                     if k != "estimator"}))
                     if c["estimator"] == REGISTRY_CANDIDATES else [c["estimator"]])
            for name in names:
                keys = {**c, "estimator": name}
                o = replace(base, **keys).validate()
                if o not in [x for _, x in out]:
                    out.append((keys, o))
        return out

    def candidate_options(self, base: RenderOptions) -> list[RenderOptions]:
        return [o for _, o in self.candidates(base)]


# The number of lights the registry's relative costs are read at, to order its estimators.
ORDER_LIGHTS = 1024


def registry_order(base: RenderOptions) -> list[str]:
    """Every registered estimator, by its relative cost per estimate (registry) at
    ORDER_LIGHTS lights with `base`'s options, then by the registry's order."""
    from manylights.lights.registry import REGISTRY
    return sorted(REGISTRY, key=lambda name: REGISTRY[name].relative_cost(
        ORDER_LIGHTS, replace(base, estimator=name)))


@dataclass
class Plan:
    """A region table and where its map comes from (an array, a ShapesMap, a MaskMap, a
    VarianceMap; None: every pixel is region 0). `budget`: mean samples per pixel of the
    whole render, pilot included, shared by the regions whose spp is "auto";
    `budget_seconds` instead: seconds of the render (trial, pilot and every host step
    included; the start-up, scene upload and program builds, apart), shared by the "auto"
    regions by their measured seconds per sample."""
    regions: dict[int, Region] | list[Region]
    map: object = None
    budget: float | None = None
    path: str | None = None
    defaults: dict = field(default_factory=dict)
    budget_seconds: float | None = None

    def __post_init__(self):
        if not isinstance(self.regions, dict):
            table = {}
            for r in self.regions:
                if r.id in table:
                    raise self.error(f"region.{r.id}", "region id given twice")
                table[r.id] = r
            self.regions = table
        bad = sorted(set(self.defaults) - _DEFAULT_KEYS)
        if bad:
            raise self.error(f"default.{bad[0]}", "not a key regions inherit "
                                                  f"(those are {', '.join(sorted(_DEFAULT_KEYS))})")
        self.regions = {rid: r if r.constant else replace(r, **{
            k: v for k, v in self.defaults.items() if getattr(r, k) is None})
            for rid, r in self.regions.items()}
        self.validate()

    def default_options(self, base: RenderOptions | None = None) -> RenderOptions:
        """The options a region with no keys of its own gets (what a pilot renders with,
        unless a trial chooses); a default estimator "auto" leaves `base`'s."""
        base = base or RenderOptions()
        return replace(base, **{k: v for k, v in self.defaults.items()
                                if k in OPTION_KEYS and not (k == "estimator" and v == AUTO)})

    @property
    def name(self) -> str:
        return str(self.path) if self.path is not None else "<plan>"

    def error(self, key: str, message: str) -> ManylightsError:
        return ManylightsError(f"{self.name}: {key}: {message}")

    def validate(self) -> "Plan":
        if not self.regions:
            raise self.error("region", "the plan has no regions")
        for rid, r in self.regions.items():
            key = f"region.{rid}"
            if r.id != rid:
                raise self.error(key, f"the table says id {r.id}")
            _check_id(rid, self, key)
            if r.estimator == AUTO:
                if not (isinstance(self.map, VarianceMap) and self.map.estimators):
                    raise self.error(f"{key}.estimator", '"auto" needs a variance map with '
                                                         'estimators to choose from')
            for k in OPTION_KEYS:
                if getattr(r, k) is not None and not (k == "estimator" and r.estimator == AUTO):
                    try:
                        RenderOptions(**{k: getattr(r, k)}).validate()
                    except (ManylightsError, TypeError) as e:
                        raise self.error(f"{key}.{k}", str(e)) from None
            if isinstance(r.spp, str):
                if r.spp != "auto":
                    raise self.error(f"{key}.spp", f"spp is a number or \"auto\" (got '{r.spp}')")
                if not isinstance(self.map, VarianceMap) or not self.budgeted:
                    raise self.error(f"{key}.spp", '"auto" needs a variance map and a budget')
            elif r.spp is not None and (not _is_int(r.spp) or r.spp < 1):
                raise self.error(f"{key}.spp", f"spp must be at least 1 (got {r.spp})")
            if r.color is not None:
                c = tuple(r.color)
                if len(c) != 3 or not all(_is_number(v) and math.isfinite(v) for v in c):
                    raise self.error(f"{key}.color", f"a colour is three finite numbers (got {c})")
            if not _is_int(r.seed_offset) or not 0 <= r.seed_offset < 2**32:
                raise self.error(f"{key}.seed_offset", "a seed offset is an integer in 0..2^32-1")
        if self.budget is not None and not (_is_number(self.budget) and self.budget > 0):
            raise self.error("budget", f"the budget must be a positive number (got {self.budget})")
        self._check_budget_seconds()
        self._check_map_ids()
        return self

    @property
    def budgeted(self) -> bool:
        return self.budget is not None or self.budget_seconds is not None

    def _check_budget_seconds(self) -> None:
        t = self.budget_seconds
        if t is None:
            return
        if not (_is_number(t) and math.isfinite(t) and t > 0):
            raise self.error("budget_seconds", f"a time budget is a positive number of "
                                               f"seconds (got {t})")
        if self.budget is not None:
            raise self.error("budget_seconds", "give budget (samples) or budget_seconds, "
                                               "not both")
        auto = [r for r in self.regions.values() if not r.constant and r.spp == "auto"]
        if not isinstance(self.map, VarianceMap) or not auto:
            raise self.error("budget_seconds", 'a time budget is shared by regions with '
                                               'spp = "auto" of a variance map')
        if not self.map.held_out:
            raise self.error("budget_seconds", 'a time budget needs decisions = "held-out"')

    def _check_map_ids(self) -> None:
        m = self.map
        if isinstance(m, ShapesMap):
            if m.units not in UNITS:
                raise self.error("map.units", f"units are {' or '.join(UNITS)} (got '{m.units}')")
            self.require_ids([m.background], "map.background")
            for i, s in enumerate(m.shapes):
                key = f"map.shape[{i}]"
                if s.units is not None and s.units not in UNITS:
                    raise self.error(f"{key}.units",
                                     f"units are {' or '.join(UNITS)} (got '{s.units}')")
                if isinstance(s, Disc):
                    if len(s.radii) != len(s.ids) or not s.radii:
                        raise self.error(key, "a disc needs as many ids as radii (at least one)")
                    if any(r <= 0 for r in s.radii) or list(s.radii) != sorted(set(s.radii)):
                        raise self.error(f"{key}.radii", "radii must be positive and increasing")
                    self.require_ids(s.ids, f"{key}.ids")
                else:
                    self.require_ids([s.id], f"{key}.id")
        elif isinstance(m, VarianceMap):
            if not _is_int(m.pilot_spp) or m.pilot_spp < 2:
                raise self.error("map.variance.pilot_spp",
                                 f"a pilot needs at least 2 samples per pixel (got {m.pilot_spp})")
            q = list(m.quantiles)
            if not q or any(not 0 < v < 1 for v in q) or q != sorted(set(q)):
                raise self.error("map.variance.quantiles",
                                 "quantiles must be increasing, strictly between 0 and 1")
            if not _is_int(m.smooth) or not 0 <= m.smooth <= 8:
                raise self.error("map.variance.smooth", "smooth is a radius in 0..8 pixels")
            if m.estimator is not None:
                try:
                    RenderOptions(estimator=m.estimator).validate()
                except ManylightsError as e:
                    raise self.error("map.variance.estimator", str(e)) from None
            if not _is_int(m.rounds) or not 1 <= m.rounds <= MAX_ROUNDS:
                raise self.error("map.variance.rounds",
                                 f"rounds must be in 1..{MAX_ROUNDS} (got {m.rounds})")
            if m.decisions not in DECISIONS:
                raise self.error("map.variance.decisions",
                                 f"decisions are {' or '.join(DECISIONS)} (got {m.decisions!r})")
            if not (_is_number(m.trial_share) and 0 < m.trial_share < 1):
                raise self.error("map.variance.trial_share",
                                 f"trial_share is a share of the budget in (0, 1) "
                                 f"(got {m.trial_share})")
            if not (_is_number(m.floor_share) and 0 <= m.floor_share < 1):
                raise self.error("map.variance.floor_share",
                                 f"floor_share is a share of the budget in [0, 1) "
                                 f"(got {m.floor_share})")
            if not _is_int(m.trial_stride) or not 1 <= m.trial_stride <= 64:
                raise self.error("map.variance.trial_stride",
                                 "the trial stride is an integer in 1..64 pixels")
            for i, c in enumerate(m.estimators):
                ckey = f"map.variance.estimators[{i}]"
                c = dict(c)
                unknown = sorted(set(c) - set(OPTION_KEYS))
                if unknown:
                    raise self.error(f"{ckey}.{unknown[0]}",
                                     f"unknown key (known: {', '.join(OPTION_KEYS)})")
                if "estimator" not in c:
                    raise self.error(ckey, "a candidate needs an estimator")
                if c["estimator"] == REGISTRY_CANDIDATES:
                    c = {**c, "estimator": RenderOptions().estimator}
                try:
                    RenderOptions(**c).validate()
                except (ManylightsError, TypeError) as e:
                    raise self.error(ckey, str(e)) from None
            self.require_ids(range(m.num_regions), "map.variance.quantiles")
        elif isinstance(m, MaskMap):
            if m.ids not in MASK_MODES:
                raise self.error("map.ids",
                                 f"ids are read as {', '.join(MASK_MODES)} (got '{m.ids}')")
        elif m is None:
            self.require_ids([0], "map")
        elif not isinstance(m, np.ndarray):
            raise self.error("map", f"a map is an array, ShapesMap, MaskMap or VarianceMap "
                                    f"(got {type(m).__name__})")

    def require_ids(self, ids, key: str) -> None:
        """Every id in `ids` has a row in the table, else an error naming those missing."""
        missing = sorted({int(i) for i in ids} - set(self.regions))
        if missing:
            raise self.error(key, f"id {_list(missing)} not in the region table "
                                  f"(it has {_list(sorted(self.regions))})")

    def region_map(self, width: int, height: int) -> np.ndarray:
        """The map for an image of this size (a VarianceMap needs a pilot: see
        manylights.selective.render), checked against the size and the table."""
        m = self.map
        if m is None:
            ids = np.zeros((height, width), np.uint8)
        elif isinstance(m, ShapesMap):
            ids = shapes_map(m, width, height)
        elif isinstance(m, MaskMap):
            ids = read_mask(m.path, width, height, m.ids, where=f"{self.name}: map.mask")
        elif isinstance(m, np.ndarray):
            ids = check_map(m, width, height, where=f"{self.name}: map")
        else:
            raise ManylightsError(f"{self.name}: map: a variance map is built from a pilot "
                                  f"render (manylights.selective.render.render_selective)")
        self.require_ids(np.unique(ids), "map")
        return ids


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _list(ids) -> str:
    ids = list(ids)
    return ", ".join(map(str, ids[:12])) + (f" (and {len(ids) - 12} more)" if len(ids) > 12 else "")


def _check_id(rid, plan: Plan, key: str) -> None:
    if not _is_int(rid) or not 0 <= rid <= MAX_REGION_ID:
        raise plan.error(key, f"a region id is an integer in 0..{MAX_REGION_ID}")
