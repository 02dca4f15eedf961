"""The estimator registry: one row per direct-light estimator, one .cl file each.

`selects_one`: the estimator is a light sampler (sample -> (light, pmf), pmf(light)) whose
one shadow ray is sent by cl/estimators/select_one.cl; otherwise its file defines
estimate_direct itself.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import ManylightsError


@dataclass(frozen=True)
class Estimator:
    name: str
    source: str             # path under cl/
    selects_one: bool
    summary: str


REGISTRY: dict[str, Estimator] = {}


def register(e: Estimator) -> Estimator:
    REGISTRY[e.name] = e
    return e


register(Estimator("all", "estimators/all.cl", False,
                   "one shadow ray to every light (N rays per sample)"))
register(Estimator("uniform", "estimators/uniform.cl", True,
                   "one light chosen with pmf 1/N"))


def get(name: str) -> Estimator:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ManylightsError(
            f"unknown estimator '{name}' (choose from {', '.join(sorted(REGISTRY))})") from None


def define_name(name: str) -> str:
    return "ESTIMATOR_" + name.upper().replace("-", "_")
