"""What a render computes, apart from the scene: estimator, integrator, MIS, budgets.

One RenderOptions is one compiled program (its -D flags); a region of a selective render
has its own. `None` for integrator and max_depth means: the scene file's."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from manylights.errors import ManylightsError

INTEGRATORS = ("direct", "path")
RIS_SOURCES = ("power", "tree")


@dataclass(frozen=True)
class RenderOptions:
    estimator: str = "uniform"
    integrator: str | None = None
    max_depth: int | None = None
    mis: bool = True               # light/BSDF multiple importance sampling (area lights)
    shadow_rays: int = 1           # next-event estimates per vertex, averaged
    candidates: int = 8            # RIS: candidates per shadow ray
    ris_source: str = "power"      # RIS: where candidates come from
    rr_depth: int = 5              # path: Russian roulette from this depth on

    def validate(self) -> "RenderOptions":
        from manylights.lights import registry as estimators
        estimators.get(self.estimator)
        if self.integrator is not None and self.integrator not in INTEGRATORS:
            raise ManylightsError(f"unknown integrator '{self.integrator}' "
                                  f"(choose from {', '.join(INTEGRATORS)})")
        if self.max_depth is not None and (self.max_depth < -1 or self.max_depth == 0):
            raise ManylightsError(f"max_depth must be -1 (unbounded) or at least 1 "
                                  f"(got {self.max_depth})")
        if not 1 <= self.shadow_rays <= 1024:
            raise ManylightsError(f"shadow_rays must be in 1..1024 (got {self.shadow_rays})")
        if not 1 <= self.candidates <= 4096:
            raise ManylightsError(f"candidates must be in 1..4096 (got {self.candidates})")
        if self.ris_source not in RIS_SOURCES:
            raise ManylightsError(f"unknown RIS source '{self.ris_source}' "
                                  f"(choose from {', '.join(RIS_SOURCES)})")
        return self

    def with_(self, **changes) -> "RenderOptions":
        return replace(self, **changes).validate()

    def as_dict(self) -> dict:
        # Flat fields: no need for asdict's recursive copy (10x slower, called per region).
        return {f.name: getattr(self, f.name) for f in fields(self)}
