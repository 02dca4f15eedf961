"""The estimator registry: one row per direct-light estimator, one .cl file each, and every
decision that depends on the estimator.

A row says
- `source`: its file under cl/ (or an absolute path: a file outside the package), and
  `includes`, the cl/ files it needs before it;
- `selects_one`: it is a light sampler (sample -> (light, pmf), pmf(light)) whose one shadow
  ray is sent by cl/lights/select_one.cl; otherwise its file defines estimate_direct itself;
- `structures`: the light structures built on the host for it (manylights.lights.structures;
  only those are built);
- `mis`: it has a pmf that MIS with BSDF sampling can use;
- `defines`: -D flags its program needs beyond ESTIMATOR_<NAME> (and ESTIMATOR_SELECTS_ONE
  for a light sampler), and `program`, for those that depend on the options: a function of
  the RenderOptions giving more files, defines and structures (ris takes its candidates'
  source's);
- `options`: the RenderOptions fields it reads (a run record keeps them, option_record);
- `relative_cost`: shadow rays, or work that costs as much, per next-event estimate, as a
  function of (number of lights, options): what passes are sized by.

Adding an estimator is its .cl file and one row here (`register`); nothing else names it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from manylights.errors import ManylightsError


@dataclass(frozen=True)
class ProgramParts:
    """What an estimator adds to a render program: files in order (after the common ones),
    -D flags, and the light structures it reads."""
    files: tuple[str, ...] = ()
    defines: tuple[str, ...] = ()
    structures: tuple[str, ...] = ()


def _one_ray(num_lights: int, options) -> int:
    return options.shadow_rays


@dataclass(frozen=True)
class Estimator:
    name: str
    source: str                       # path under cl/, or an absolute path
    selects_one: bool
    summary: str
    structures: tuple[str, ...] = ()  # manylights.lights.structures names
    mis: bool = True
    cost: str = "O(1)"                # per shading point, as documentation says it
    includes: tuple[str, ...] = ()    # cl/ files the estimator's file needs before it
    defines: tuple[str, ...] = ()
    options: tuple[str, ...] = ()     # RenderOptions fields it reads
    relative_cost: Callable[[int, object], int] = field(default=_one_ray, compare=False)
    # It learns during the render (manylights.lights.learned.Learner): each render of it
    # keeps its own state, updated between launches at fixed sample indices.
    learns: bool = False
    program: Callable[[object], ProgramParts] | None = field(default=None, compare=False)

    def program_parts(self, options) -> ProgramParts:
        """Files, defines and structures of this estimator's part of a program."""
        extra = self.program(options) if self.program is not None else ProgramParts()
        files = extra.files + self.includes + (self.source,)
        defines = (define_name(self.name),) + extra.defines + self.defines
        if self.selects_one:
            files += ("lights/select_one.cl",)
            defines += ("ESTIMATOR_SELECTS_ONE",)
        return ProgramParts(tuple(dict.fromkeys(files)), tuple(dict.fromkeys(defines)),
                            tuple(dict.fromkeys(self.structures + extra.structures)))


REGISTRY: dict[str, Estimator] = {}


def register(e: Estimator) -> Estimator:
    REGISTRY[e.name] = e
    return e


def _ris_program(options) -> ProgramParts:
    """RIS draws its candidates with another light sampler's light_sampler_sample."""
    source = get(options.ris_source)
    return ProgramParts(source.includes + (source.source,),
                        ("ESTIMATOR_SELECTS_ONE", f"RIS_CANDIDATES={options.candidates}",
                         "RIS_SOURCE_" + options.ris_source.upper()),
                        source.structures)


register(Estimator("all", "lights/all.cl", False,
                   "one shadow ray to every light (N rays per sample)", cost="O(N) rays",
                   relative_cost=lambda n, o: o.shadow_rays * n))
register(Estimator("uniform", "lights/uniform.cl", True, "one light chosen with pmf 1/N"))
register(Estimator("power", "lights/power.cl", True,
                   "pmf proportional to emitted power (alias table)", ("alias",)))
# For sizing passes, each light's streamed weight counts as an eighth of a shadow ray (a
# rough weight, not a measurement).
register(Estimator("contribution", "lights/contribution.cl", True,
                   "pmf proportional to unoccluded contribution (streaming reservoir)",
                   cost="O(N)", includes=("lights/light_weight.cl",),
                   relative_cost=lambda n, o: o.shadow_rays + n // 8))
register(Estimator("contribution-cdf", "lights/contribution_cdf.cl", True,
                   "as contribution, by an explicit per-point CDF and binary search",
                   cost="O(N)", includes=("lights/light_weight.cl",),
                   defines=("CDF_SCRATCH=1",),   # its N floats of scratch per work-item
                   relative_cost=lambda n, o: o.shadow_rays + n // 8))
register(Estimator("tree", "lights/tree.cl", True,
                   "pmf from importance bounds down a light BVH (one 48-bit uniform)",
                   ("tree",), cost="O(log N)", includes=("lights/tree_descent.cl",)))
register(Estimator("ris", "lights/ris.cl", False,
                   "resampled importance sampling of M candidates from power or tree",
                   mis=False, cost="O(M)", options=("candidates", "ris_source"),
                   program=_ris_program,
                   relative_cost=lambda n, o: o.shadow_rays + o.candidates // 4))


register(Estimator("learned", "lights/learned.cl", True,
                   "the tree's choice steered per cell of shading points by the light that "
                   "arrived there, shadow rays included (a defensive share stays the tree's)",
                   ("tree", "learned"), cost="O(log N)", includes=("lights/tree_descent.cl",),
                   defines=("LIGHT_SAMPLER_OUTCOMES",), learns=True))


def get(name: str) -> Estimator:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ManylightsError(
            f"unknown estimator '{name}' (choose from {', '.join(sorted(REGISTRY))})") from None


def define_name(name: str) -> str:
    return "ESTIMATOR_" + name.upper().replace("-", "_")


def option_record(options) -> dict:
    """The estimator-dependent options of a run record: every field some row's `options`
    names, with its value where `options.estimator` reads it and None where it does not."""
    used = get(options.estimator).options
    keys = dict.fromkeys(k for e in REGISTRY.values() for k in e.options)
    return {k: getattr(options, k) if k in used else None for k in keys}
