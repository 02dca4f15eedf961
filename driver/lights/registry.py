"""The estimator registry: one row per direct-light estimator, one .cl file each.

`selects_one`: the estimator is a light sampler (sample -> (light, pmf), pmf(light)) whose
one shadow ray is sent by cl/lights/select_one.cl; otherwise its file defines
estimate_direct itself. `structures`: the light structures built on the host for it
(only those are built). `mis`: it has a pmf that MIS with BSDF sampling can use.
"""

from __future__ import annotations

from dataclasses import dataclass

from manylights.errors import ManylightsError


@dataclass(frozen=True)
class Estimator:
    name: str
    source: str                       # path under cl/
    selects_one: bool
    summary: str
    structures: tuple[str, ...] = ()  # "alias", "tree"
    mis: bool = True
    cost: str = "O(1)"
    includes: tuple[str, ...] = ()    # cl/ files the estimator's file needs before it


REGISTRY: dict[str, Estimator] = {}


def register(e: Estimator) -> Estimator:
    REGISTRY[e.name] = e
    return e


register(Estimator("all", "lights/all.cl", False,
                   "one shadow ray to every light (N rays per sample)", cost="O(N) rays"))
register(Estimator("uniform", "lights/uniform.cl", True, "one light chosen with pmf 1/N"))
register(Estimator("power", "lights/power.cl", True,
                   "pmf proportional to emitted power (alias table)", ("alias",)))
register(Estimator("contribution", "lights/contribution.cl", True,
                   "pmf proportional to unoccluded contribution (streaming reservoir)",
                   cost="O(N)", includes=("lights/light_weight.cl",)))
register(Estimator("contribution-cdf", "lights/contribution_cdf.cl", True,
                   "as contribution, by an explicit per-point CDF and binary search",
                   cost="O(N)", includes=("lights/light_weight.cl",)))
register(Estimator("tree", "lights/tree.cl", True,
                   "pmf from importance bounds down a light BVH (one 48-bit uniform)",
                   ("tree",), cost="O(log N)"))
register(Estimator("ris", "lights/ris.cl", False,
                   "resampled importance sampling of M candidates from power or tree",
                   mis=False, cost="O(M)"))


def get(name: str) -> Estimator:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ManylightsError(
            f"unknown estimator '{name}' (choose from {', '.join(sorted(REGISTRY))})") from None


def define_name(name: str) -> str:
    return "ESTIMATOR_" + name.upper().replace("-", "_")


# RenderOptions fields that only some estimators read, and which read them.
ESTIMATOR_OPTIONS = {"candidates": ("ris",), "ris_source": ("ris",)}


def option_record(options) -> dict:
    """The estimator-dependent options of a run record: each field of ESTIMATOR_OPTIONS, with
    its value where `options.estimator` reads it and None where it does not."""
    return {k: getattr(options, k) if options.estimator in users else None
            for k, users in ESTIMATOR_OPTIONS.items()}
