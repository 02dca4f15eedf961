"""The plan file (TOML) parser: `load_plan` reads a plan into a manylights.selective.plan.Plan,
every error one line naming the file and the key. The format is in the README ("Selective
rendering") and in the commented plans of scenes/plans/."""

from __future__ import annotations

import tomllib
from dataclasses import fields
from pathlib import Path

from manylights.errors import ManylightsError
from manylights.selective.maps import MAX_REGION_ID, Disc, MaskMap, Rect, ShapesMap
from manylights.selective.plan import (AUTO, OPTION_KEYS, Plan, Region,
                                       VarianceMap, _is_int, _is_number)

_REGION_KEYS = {f.name for f in fields(Region)} - {"id"}
_TOP_KEYS = {"map", "region", "default", "budget", "budget_seconds"}
_MAP_KEYS = {"mask", "ids", "shape", "background", "units", "variance"}
_SHAPE_KEYS = {"rect": {"type", "min", "max", "id", "units"},
               "disc": {"type", "center", "radii", "ids", "units"}}
_VARIANCE_KEYS = {"pilot_spp", "estimator", "quantiles", "smooth", "estimators",
                  "trial_stride", "rounds", "floor_share", "decisions", "trial_share"}


class _File:
    """Error helpers that name the plan file and the key."""

    def __init__(self, path):
        self.path = path

    def error(self, key, message):
        return ManylightsError(f"{self.path}: {key}: {message}")

    def table(self, value, key):
        if not isinstance(value, dict):
            raise self.error(key, f"expected a table (got {_toml_type(value)})")
        return value

    def keys(self, table, allowed, key):
        unknown = sorted(set(table) - set(allowed))
        if unknown:
            raise self.error(f"{key}.{unknown[0]}" if key else unknown[0],
                             f"unknown key (known: {', '.join(sorted(allowed))})")

    def number(self, v, key, integer=False):
        ok = _is_int(v) if integer else _is_number(v)
        if not ok:
            raise self.error(key, f"expected {'an integer' if integer else 'a number'} "
                                  f"(got {_toml_type(v)} {v!r})")
        return v

    def numbers(self, v, key, n=None, integer=False):
        if not isinstance(v, list) or (n is not None and len(v) != n):
            raise self.error(key, f"expected a list of {n or 'some'} numbers (got {v!r})")
        return tuple(self.number(x, key, integer) for x in v)


def _toml_type(v) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(v), type(v).__name__)


def _region_fields(f: _File, table: dict, key: str) -> dict:
    f.keys(table, _REGION_KEYS, key)
    out = {}
    for k, v in table.items():
        kk = f"{key}.{k}"
        if k in ("estimator", "integrator", "ris_source", "name"):
            if not isinstance(v, str):
                raise f.error(kk, f"expected a string (got {_toml_type(v)})")
        elif k == "mis":
            if not isinstance(v, bool):
                raise f.error(kk, f"expected true or false (got {_toml_type(v)})")
        elif k == "spp":
            if v != "auto":
                f.number(v, kk, integer=True)
                if v < 1:
                    raise f.error(kk, f"spp must be at least 1 (got {v})")
        elif k == "color":
            v = f.numbers(v, kk, 3)
        else:
            f.number(v, kk, integer=True)
        out[k] = v
    if "color" in out:
        clash = sorted(set(out) - {"color", "name"})
        if clash:
            raise f.error(f"{key}.{clash[0]}", "a constant-colour region is not rendered; "
                                               "drop either color or this key")
    return out


def _shape(f: _File, s, key: str):
    s = f.table(s, key)
    kind = s.get("type")
    if kind not in _SHAPE_KEYS:
        raise f.error(f"{key}.type", f"a shape is rect or disc (got {kind!r})")
    f.keys(s, _SHAPE_KEYS[kind], key)
    for k in _SHAPE_KEYS[kind] - {"units"}:
        if k not in s:
            raise f.error(f"{key}.{k}", f"a {kind} needs {k}")
    units = s.get("units")
    if kind == "rect":
        x0, y0 = f.numbers(s["min"], f"{key}.min", 2)
        x1, y1 = f.numbers(s["max"], f"{key}.max", 2)
        return Rect(x0, y0, x1, y1, f.number(s["id"], f"{key}.id", True), units)
    center = f.numbers(s["center"], f"{key}.center", 2)
    radii = f.numbers(s["radii"], f"{key}.radii")
    ids = f.numbers(s["ids"], f"{key}.ids", integer=True)
    return Disc(center, radii, ids, units)


def _map(f: _File, m: dict, folder: Path):
    m = f.table(m, "map")
    f.keys(m, _MAP_KEYS, "map")
    sources = [k for k in ("mask", "shape", "variance") if k in m]
    if len(sources) != 1:
        raise f.error("map", "give exactly one of mask, shape or variance "
                             f"(got {', '.join(sources) or 'none'})")
    src = sources[0]
    extra = sorted(set(m) - {src} - {"mask": {"ids"}, "shape": {"background", "units"},
                                       "variance": set()}[src])
    if extra:
        raise f.error(f"map.{extra[0]}", f"does not go with map.{src}")
    if src == "mask":
        if not isinstance(m["mask"], str):
            raise f.error("map.mask", "expected a path (relative to the plan file)")
        return MaskMap(str(folder / m["mask"]), m.get("ids", "auto"))
    if src == "shape":
        shapes = m["shape"]
        if not isinstance(shapes, list):
            raise f.error("map.shape", "expected [[map.shape]] tables")
        return ShapesMap(tuple(_shape(f, s, f"map.shape[{i}]") for i, s in enumerate(shapes)),
                         f.number(m.get("background", 0), "map.background", True),
                         m.get("units", "fraction"))
    v = f.table(m["variance"], "map.variance")
    f.keys(v, _VARIANCE_KEYS, "map.variance")
    # Numbers (integers but for floor_share), each checked again by Plan.validate.
    args = {key: f.number(v[key], f"map.variance.{key}", not key.endswith("_share"))
            for key in ("pilot_spp", "smooth", "trial_stride", "rounds", "floor_share",
                        "trial_share") if key in v}
    if "decisions" in v:
        if not isinstance(v["decisions"], str):
            raise f.error("map.variance.decisions", "expected a string")
        args["decisions"] = v["decisions"]
    if "quantiles" in v:
        args["quantiles"] = f.numbers(v["quantiles"], "map.variance.quantiles")
    if "estimator" in v:
        if not isinstance(v["estimator"], str):
            raise f.error("map.variance.estimator", "expected a string")
        args["estimator"] = v["estimator"]
    if "estimators" in v:
        cands = v["estimators"]
        if not isinstance(cands, list) or not cands:
            raise f.error("map.variance.estimators",
                          "expected a list of estimator names or tables of options")
        args["estimators"] = tuple(_candidate(f, c, f"map.variance.estimators[{i}]")
                                   for i, c in enumerate(cands))
    return VarianceMap(**args)


def _candidate(f: _File, c, key: str) -> dict:
    """One estimator candidate of a variance map: a name, or a table of option keys."""
    if isinstance(c, str):
        return {"estimator": c}
    c = f.table(c, key)
    f.keys(c, OPTION_KEYS, key)
    fields_ = _region_fields(f, c, key)
    if fields_.get("estimator") == AUTO:
        raise f.error(f"{key}.estimator", 'a candidate is an estimator, not "auto"')
    return fields_


def load_plan(path) -> Plan:
    """Read a plan file (TOML). Every error is one line naming the file and the key."""
    path = Path(path)
    f = _File(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise ManylightsError(f"{path}: cannot read the plan ({e.strerror})") from None
    except UnicodeDecodeError:
        raise ManylightsError(f"{path}: a plan is a UTF-8 TOML file") from None
    except tomllib.TOMLDecodeError as e:
        raise ManylightsError(f"{path}: not valid TOML ({e})") from None
    f.keys(data, _TOP_KEYS, "")
    default = _region_fields(f, f.table(data.get("default", {}), "default"), "default")
    table = f.table(data.get("region", {}), "region")
    regions = []
    for k, v in table.items():
        key = f"region.{k}"
        if not (k.isascii() and k.isdigit()) or int(k) > MAX_REGION_ID:
            raise f.error(key, f"a region id is an integer in 0..{MAX_REGION_ID} ([region.0], ...)")
        regions.append(Region(int(k), **_region_fields(f, f.table(v, key), key)))
    if not regions:
        raise f.error("region", "the plan has no [region.N] tables")
    budget = data.get("budget")
    if budget is not None:
        f.number(budget, "budget")
    seconds = data.get("budget_seconds")
    if seconds is not None:
        f.number(seconds, "budget_seconds")
    m = _map(f, data["map"], path.parent) if "map" in data else None
    return Plan(regions, m, budget, str(path), default, seconds)
