"""Estimator variants for one comparison: `tree`, `ris:candidates=4`,
`ris:candidates=16:source=tree`, ... Each is an estimator name and `key=value` changes to the
shared RenderOptions, separated by ':'; it is labelled as written, so that two variants of
one estimator are two curves and two rows."""

from __future__ import annotations

from dataclasses import dataclass

from manylights.errors import ManylightsError

# key as written -> (RenderOptions field, parser of the value)
_BOOLS = {"on": True, "true": True, "1": True, "off": False, "false": False, "0": False}


def _int(key, text):
    try:
        return int(text)
    except ValueError:
        raise ManylightsError(f"variant key {key}: '{text}' is not a whole number") from None


def _bool(key, text):
    if text.lower() not in _BOOLS:
        raise ManylightsError(f"variant key {key}: '{text}' is not on or off")
    return _BOOLS[text.lower()]


KEYS = {
    "candidates": ("candidates", _int),
    "source": ("ris_source", lambda k, t: t),
    "ris_source": ("ris_source", lambda k, t: t),
    "shadow_rays": ("shadow_rays", _int),
    "integrator": ("integrator", lambda k, t: t),
    "max_depth": ("max_depth", _int),
    "rr_depth": ("rr_depth", _int),
    "mis": ("mis", _bool),
}


@dataclass(frozen=True)
class Variant:
    label: str       # as written, e.g. "ris:candidates=4"
    options: object  # RenderOptions

    @property
    def estimator(self) -> str:
        return self.options.estimator


def parse_variant(text: str, base) -> Variant:
    """One variant from `name[:key=value]...` on top of the RenderOptions `base`."""
    from manylights.lights import registry
    label = text.strip()
    name, *items = [p.strip() for p in label.split(":")]
    if not name:
        raise ManylightsError(f"--estimators: '{label}' has no estimator name")
    registry.get(name)
    changes = {"estimator": name}
    for item in items:
        key, eq, value = item.partition("=")
        key = key.strip().replace("-", "_")
        if not eq or not value.strip():
            raise ManylightsError(f"--estimators: '{item}' in '{label}' is not key=value")
        if key not in KEYS:
            raise ManylightsError(f"--estimators: unknown key '{key}' in '{label}' "
                                  f"(known: {', '.join(sorted(KEYS))})")
        field, parse = KEYS[key]
        if field in changes:
            raise ManylightsError(f"--estimators: '{key}' is given twice in '{label}'")
        changes[field] = parse(key, value.strip())
    try:
        return Variant(label, base.with_(**changes))
    except ManylightsError as e:
        raise ManylightsError(f"--estimators: '{label}': {e}") from None


def parse_variants(text: str, base) -> list[Variant]:
    """Comma-separated variants, in order, each label once."""
    labels = list(dict.fromkeys(p.strip() for p in text.split(",") if p.strip()))
    if not labels:
        raise ManylightsError("--estimators: no estimators given")
    return [parse_variant(lbl, base) for lbl in labels]
