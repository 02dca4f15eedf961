"""A parser for the subset of Mitsuba 3's XML scene format that manylights renders.

The subset: a `perspective` sensor (`independent` sampler, `hdrfilm` film, `box` filter),
the `direct` and `path` integrators, `diffuse` and `twosided` BSDFs, `rectangle`, `cube`,
`obj` and `ply` shapes with `area` emitters, `point` emitters, `<default>` and `$name`
parameters. Anything outside it is refused with a SceneError that names the file and line
rather than rendered differently from Mitsuba. Geometry follows Mitsuba's conventions (see
manylights.scene.model), so one file renders the same here and there.

The XML is read with expat directly, so that every element keeps its line number, and
entity declarations are refused, so neither entity expansion bombs nor external entities
can be smuggled in.
"""

from __future__ import annotations

import math
import os
import re
from xml.parsers import expat

import numpy as np

from manylights.scene import meshes
from manylights.scene import transform as tf
from manylights.errors import SceneError
from manylights.scene.model import (LIGHT_PARALLELOGRAM, LIGHT_POINT, LIGHT_TRIANGLE, Lights, Material,
                    Scene, Sensor)

MAX_PIXELS = 2 ** 26
MAX_SPP = 2 ** 24
_BLOCK = 1 << 16   # triangles a block, where a mesh's triangles are worked on in blocks

_VALUE_TAGS = ("float", "integer", "boolean", "string", "rgb", "point", "vector", "transform")
_PLUGIN_TAGS = ("integrator", "sensor", "sampler", "film", "rfilter", "bsdf", "shape",
                "emitter")
_FOV_AXES = ("x", "y", "diagonal", "smaller", "larger")
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
                     r"|[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_INTEGER = re.compile(r"[+-]?[0-9]+")
_PARAMETER = re.compile(r"\\\$|\$(\w*)", re.ASCII)   # an escaped dollar, or $name
_VERSION = re.compile(r"[0-9]+(?:\.[0-9]+){0,2}")

# The rectangle's square, and the cube's corners (index bits: x, y, z > 0), as quads
# (corner, corner + e1, corner + e1 + e2, corner + e2) with cross(e1, e2) along the
# outward normal. Each quad is the triangles (0, 1, 2) and (0, 2, 3).
_RECT_VERTS = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], np.float64)
_RECT_QUADS = np.array([[0, 1, 2, 3]])
_CUBE_VERTS = np.array([[(i & 1) * 2 - 1, (i >> 1 & 1) * 2 - 1, (i >> 2 & 1) * 2 - 1]
                        for i in range(8)], np.float64)
_CUBE_QUADS = np.array([[1, 3, 7, 5], [0, 4, 6, 2],    # +x, -x
                        [2, 6, 7, 3], [0, 1, 5, 4],    # +y, -y
                        [4, 5, 7, 6], [0, 2, 3, 1]])   # +z, -z


def load_scene(path, defines: dict[str, str] | None = None) -> Scene:
    """Load a scene file; `defines` set `$name` parameters and override `<default>`s, as
    Mitsuba's `-D name=value` does. Mesh files are found relative to the scene's folder."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise SceneError(f"cannot read scene file: {e.strerror or e}", path) from None
    return parse_scene_string(data, path=path, defines=defines,
                              base_dir=os.path.dirname(os.path.abspath(path)))


def parse_scene_string(text: str | bytes, path: str = "<string>",
                       defines: dict[str, str] | None = None,
                       base_dir: str | None = None) -> Scene:
    """Parse a scene from its XML text. `path` only names the source in errors (and is
    kept as Scene.path); relative mesh file names are resolved against `base_dir`, or the
    current directory when it is None."""
    root = _read_xml(text, path)
    return _SceneParser(path, defines, base_dir).scene(root)


# ------------------------------------------------------------------------------ XML tree

class _Node:
    __slots__ = ("tag", "attrs", "line", "children")

    def __init__(self, tag: str, attrs: dict[str, str], line: int):
        self.tag = tag
        self.attrs = attrs
        self.line = line
        self.children: list[_Node] = []


def _read_xml(text: str | bytes, path: str) -> _Node:
    """The element tree of `text` (character data is ignored, as Mitsuba ignores it)."""
    parser = expat.ParserCreate()
    stack: list[_Node] = []
    roots: list[_Node] = []

    def start(tag, attrs):
        node = _Node(tag, attrs, parser.CurrentLineNumber)
        (stack[-1].children if stack else roots).append(node)
        stack.append(node)

    def end(_tag):
        stack.pop()

    def refuse_entity(name, *_args):
        raise SceneError(f"entity declarations are not allowed (<!ENTITY {name}>)",
                         path, parser.CurrentLineNumber)

    def refuse_external(*_args):
        raise SceneError("external entities are not allowed", path,
                         parser.CurrentLineNumber)

    def refuse_skipped(name, _is_parameter):
        raise SceneError(f"undefined entity &{name};", path, parser.CurrentLineNumber)

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    parser.EntityDeclHandler = refuse_entity
    parser.ExternalEntityRefHandler = refuse_external
    parser.SkippedEntityHandler = refuse_skipped
    parser.SetParamEntityParsing(expat.XML_PARAM_ENTITY_PARSING_NEVER)
    try:
        parser.Parse(text, True)
    except expat.ExpatError as e:
        raise SceneError(f"malformed XML: {expat.ErrorString(e.code)}", path, e.lineno) from None
    except (LookupError, ValueError, UnicodeError) as e:
        # An encoding named in the XML declaration that Python's codecs cannot supply.
        raise SceneError(f"malformed XML: unusable encoding ({_one_line(str(e))})",
                         path, parser.CurrentLineNumber) from None
    return roots[0]


def _one_line(s: str) -> str:
    return " ".join(s.split())


def _show(s: str) -> str:
    """A user-supplied string quoted for a one-line message."""
    return repr(s if len(s) <= 60 else s[:57] + "...")


# ------------------------------------------------------------------------------ parameters

class _Props:
    """The named values (`<float name=...>`, `<transform name=...>`, ...) of one plugin
    element, taken by name by the plugin's reader; whatever is left is refused."""

    def __init__(self, parser: _SceneParser, node: _Node, label: str,
                 values: list[_Node]):
        self._p = parser
        self._node = node
        self.label = label
        self._items: dict[str, tuple[_Node, dict[str, str]]] = {}
        for child in values:
            if child.tag != "transform":
                parser.childless(child)
            if child.tag in ("point", "vector"):
                attrs = parser.attrs(child, ("name",), ("value", "x", "y", "z"))
            elif child.tag == "transform":
                attrs = parser.attrs(child, ("name",))
            else:
                attrs = parser.attrs(child, ("name", "value"))
            if attrs["name"] in self._items:
                parser.fail(f"duplicate parameter {_show(attrs['name'])} of {label}",
                            child.line)
            self._items[attrs["name"]] = (child, attrs)

    def _take(self, name: str, tags: tuple[str, ...], required: bool):
        item = self._items.pop(name, None)
        if item is None:
            if required:
                self._p.fail(f"missing parameter {_show(name)} of {self.label}",
                             self._node.line)
            return None
        node, attrs = item
        if node.tag not in tags:
            self._p.fail(f"parameter {_show(name)} of {self.label} must be <{tags[0]}>, "
                         f"not <{node.tag}>", node.line)
        return node, attrs

    def _what(self, name: str) -> str:
        return f"{_show(name)} of {self.label}"

    def float(self, name: str, default: float | None = None,
              required: bool = False) -> float | None:
        item = self._take(name, ("float", "integer"), required)
        if item is None:
            return default
        return self._p.number(item[1]["value"], self._what(name), item[0].line)

    def integer(self, name: str, default: int | None = None) -> int | None:
        item = self._take(name, ("integer",), False)
        if item is None:
            return default
        node, attrs = item
        text = attrs["value"].strip()
        # (The length test keeps int() away from absurdly long digit strings.)
        if not (_INTEGER.fullmatch(text) and len(text) <= 20
                and -2 ** 63 <= int(text) < 2 ** 63):
            self._p.fail(f"{self._what(name)}: {_show(attrs['value'])} is not an integer",
                         node.line)
        return int(text)

    def boolean(self, name: str, default: bool) -> bool:
        item = self._take(name, ("boolean",), False)
        if item is None:
            return default
        node, attrs = item
        text = attrs["value"].strip().lower()
        if text not in ("true", "false"):
            self._p.fail(f"{self._what(name)}: {_show(attrs['value'])} is not true or false",
                         node.line)
        return text == "true"

    def string(self, name: str, default: str | None = None,
               required: bool = False) -> str | None:
        item = self._take(name, ("string",), required)
        return default if item is None else item[1]["value"]

    def color(self, name: str, default: float, upper: float = math.inf) -> np.ndarray:
        """An RGB triple (`<rgb>` with 1 or 3 numbers, or `<float>`) in [0, upper]."""
        item = self._take(name, ("rgb", "float"), False)
        if item is None:
            return np.full(3, float(default))
        node, attrs = item
        what = self._what(name)
        v = self._p.numbers(attrs["value"], what, node.line)
        if len(v) not in (1, 3) or (node.tag == "float" and len(v) != 1):
            self._p.fail(f"{what} needs {'1' if node.tag == 'float' else '1 or 3'} numbers, "
                         f"got {len(v)}", node.line)
        rgb = np.array(v * 3 if len(v) == 1 else v, dtype=np.float64)
        if (rgb < 0).any():
            self._p.fail(f"{what} must not be negative, got {_fmt(rgb)}", node.line)
        if (rgb > upper).any():
            self._p.fail(f"{what} must be at most {upper:g}, got {_fmt(rgb)}", node.line)
        return rgb

    def point(self, name: str) -> np.ndarray | None:
        item = self._take(name, ("point", "vector"), False)
        if item is None:
            return None
        return self._p.xyz(item[0], item[1], None, self._what(name))

    def transform(self, name: str = "to_world") -> np.ndarray | None:
        item = self._take(name, ("transform",), False)
        return None if item is None else self._p.transform(item[0])

    def finish(self, unsupported: tuple[str, ...] = ()) -> None:
        """Refuse every parameter no reader took (Mitsuba would use or reject it)."""
        for name, (node, _attrs) in self._items.items():
            kind = "unsupported" if name in unsupported else "unknown"
            self._p.fail(f"{kind} parameter {_show(name)} of {self.label}", node.line)


def _fmt(v: np.ndarray) -> str:
    return " ".join(f"{x:g}" for x in v)


# ------------------------------------------------------------------------------ the parser

class _SceneParser:
    def __init__(self, path: str, defines: dict[str, str] | None, base_dir: str | None):
        self.path = path
        self.base_dir = base_dir
        self.params: dict[str, str] = {k: str(v) for k, v in (defines or {}).items()}
        self.sensor: Sensor | None = None
        self.has_integrator = False
        self.integrator = "direct"
        self.max_depth = 2           # what `direct` computes, in max_depth's terms
        self.hide_emitters = False
        self.materials: list[Material] = []
        self.bsdf_ids: dict[str, int] = {}
        self.default_material: int | None = None
        # Per shape: (triangles, material index or (ref id, line), tri_light).
        self.chunks: list[tuple[np.ndarray, int | tuple[str, int], np.ndarray]] = []
        # Per batch of lights: (type, count, emission (3,) or (count, 3), the corners and
        # edges (p, e1, e2), or for a mesh's triangles the index of their chunk, whose
        # triangles they are read from once those are concatenated: no per-light copy of
        # them is held beside the triangles meanwhile).
        self.lights: list[tuple[int, int, np.ndarray, tuple | int]] = []
        self.num_lights = 0
        self.skipped = 0

    # -- errors and attributes

    def fail(self, message: str, line: int | None):
        raise SceneError(_one_line(message), self.path, line)

    def attrs(self, node: _Node, required: tuple[str, ...] = (),
              optional: tuple[str, ...] = ()) -> dict[str, str]:
        """The attributes of `node` with `$name` parameters substituted, checked against
        the ones the element may (optional) and must (required) have."""
        out = {}
        for key, raw in node.attrs.items():
            if key not in required and key not in optional:
                self.fail(f"unexpected attribute {_show(key)} of <{node.tag}>", node.line)
            out[key] = _PARAMETER.sub(lambda m: self._substitute(m, node), raw)
        for key in required:
            if key not in out:
                self.fail(f"<{node.tag}> needs attribute {_show(key)}", node.line)
        return out

    def _substitute(self, m: re.Match, node: _Node) -> str:
        if m.group(1) is None:       # "\$" is a literal dollar
            return "$"
        name = m.group(1)
        if name not in self.params:
            self.fail(f"undefined parameter ${name} in <{node.tag}>", node.line)
        return self.params[name]

    def childless(self, node: _Node) -> None:
        if node.children:
            self.fail(f"<{node.tag}> cannot contain <{node.children[0].tag}>",
                      node.children[0].line)

    def plugin(self, node: _Node, types: tuple[str, ...], where: str = "") -> tuple[str, str]:
        """Check a plugin element's attributes: (its type, which must be one of `types`,
        and the label that names it in messages)."""
        kind = self.attrs(node, ("type",), ("id", "name"))["type"]
        if kind not in types:
            self.fail(f"unsupported <{node.tag}> type {_show(kind)}{where}", node.line)
        return kind, f"<{node.tag} type={kind!r}>"

    def split(self, node: _Node, label: str) -> tuple[_Props, list[_Node]]:
        """A plugin's named values, and its nested plugins and references."""
        values, nested = [], []
        for child in node.children:
            if child.tag in _VALUE_TAGS:
                values.append(child)
            elif child.tag in _PLUGIN_TAGS or child.tag == "ref":
                nested.append(child)
            else:
                self.fail(f"unsupported element <{child.tag}> in {label}", child.line)
        return _Props(self, node, label, values), nested

    def leaf(self, node: _Node, label: str) -> _Props:
        """The named values of a plugin that nests no other plugin."""
        props, nested = self.split(node, label)
        for child in nested:
            self.fail(f"unsupported element <{child.tag}> in {label}", child.line)
        return props

    # -- numbers

    def numbers(self, text: str, what: str, line: int) -> list[float]:
        """Finite numbers separated by spaces and/or commas, as Mitsuba tokenizes them."""
        out = []
        for tok in filter(None, re.split(r"[\s,]+", text)):
            if not _NUMBER.fullmatch(tok):
                self.fail(f"{what}: cannot read {_show(tok)} as a number", line)
            x = float(tok)
            if not math.isfinite(x):
                self.fail(f"{what}: {_show(tok)} is not a finite number", line)
            out.append(x)
        return out

    def number(self, text: str, what: str, line: int) -> float:
        v = self.numbers(text, what, line)
        if len(v) != 1:
            self.fail(f"{what} needs one number, got {len(v)}", line)
        return v[0]

    def xyz(self, node: _Node, attrs: dict[str, str], default: float | None,
            what: str) -> np.ndarray:
        """A vector from `value` (1 number, repeated, or 3) or from `x`, `y`, `z`, where a
        missing component is `default` (or an error if that is None)."""
        if "value" in attrs:
            if any(k in attrs for k in "xyz"):
                self.fail(f"{what}: cannot mix 'value' with 'x'/'y'/'z'", node.line)
            v = self.numbers(attrs["value"], what, node.line)
            if len(v) not in (1, 3):
                self.fail(f"{what} needs 1 or 3 numbers, got {len(v)}", node.line)
            return np.array(v * 3 if len(v) == 1 else v, dtype=np.float64)
        out = []
        for k in "xyz":
            if k in attrs:
                out.append(self.number(attrs[k], f"{what} {k}", node.line))
            elif default is None:
                self.fail(f"{what} needs 'value' or 'x', 'y' and 'z'", node.line)
            else:
                out.append(default)
        return np.array(out)

    def transform(self, node: _Node) -> np.ndarray:
        """A `<transform>`: its operations composed in document order, each later one
        applied after the earlier ones (left-multiplied), as in Mitsuba."""
        m = tf.identity()
        for op in node.children:
            what = f"<{op.tag}>"
            self.childless(op)
            try:
                if op.tag == "translate":
                    a = self.attrs(op, (), ("value", "x", "y", "z"))
                    t = tf.translate(self.xyz(op, a, 0.0, what))
                elif op.tag == "scale":
                    a = self.attrs(op, (), ("value", "x", "y", "z"))
                    t = tf.scale(self.xyz(op, a, 1.0, what))
                elif op.tag == "rotate":
                    a = self.attrs(op, ("angle",), ("value", "x", "y", "z"))
                    t = tf.rotate(self.xyz(op, a, 0.0, what),
                                  self.number(a["angle"], f"{what} angle", op.line))
                elif op.tag == "lookat":
                    a = self.attrs(op, ("origin", "target"), ("up",))
                    vec = {k: self.numbers(a[k], f"{what} {k}", op.line) for k in a}
                    t = tf.lookat(vec["origin"], vec["target"], vec.get("up"))
                elif op.tag == "matrix":
                    a = self.attrs(op, ("value",))
                    t = tf.matrix(self.numbers(a["value"], what, op.line))
                else:
                    self.fail(f"unsupported element <{op.tag}> in <transform>", op.line)
            except ValueError as e:
                self.fail(f"{what}: {e}", op.line)
            with np.errstate(all="ignore"):
                m = t @ m
            if not np.isfinite(m).all():
                self.fail(f"{what}: the transform overflows", op.line)
        return m

    # -- the scene

    def scene(self, root: _Node) -> Scene:
        if root.tag != "scene":
            self.fail(f"the root element must be <scene>, not <{root.tag}>", root.line)
        version = self.attrs(root, ("version",))["version"]
        if not _VERSION.fullmatch(version.strip()):
            self.fail(f"<scene> version {_show(version)} is not a version number", root.line)
        for child in root.children:
            if child.tag == "default":
                self.childless(child)
                a = self.attrs(child, ("name", "value"))
                if not re.fullmatch(r"\w+", a["name"], re.ASCII):
                    self.fail(f"<default> name {_show(a['name'])} is not a parameter name",
                              child.line)
                # Values from the caller (and earlier defaults) win, as in Mitsuba.
                self.params.setdefault(a["name"], a["value"])
            elif child.tag == "integrator":
                self.read_integrator(child)
            elif child.tag == "sensor":
                if self.sensor is not None:
                    self.fail("more than one <sensor> (exactly one is supported)", child.line)
                self.sensor = self.read_sensor(child)
            elif child.tag == "bsdf":
                self.top_level_bsdf(child)
            elif child.tag == "shape":
                self.read_shape(child)
            elif child.tag == "emitter":
                self.read_point_emitter(child)
            else:
                self.fail(f"unsupported element <{child.tag}> in <scene>", child.line)
        if self.sensor is None:
            self.fail("the scene has no <sensor>", root.line)
        return self.assemble()

    def read_integrator(self, node: _Node) -> None:
        if self.has_integrator:
            self.fail("more than one <integrator>", node.line)
        self.has_integrator = True
        kind, label = self.plugin(node, ("direct", "path"))
        props = self.leaf(node, label)
        self.integrator = kind
        self.hide_emitters = props.boolean("hide_emitters", False)
        if kind == "path":
            self.max_depth = props.integer("max_depth", -1)
            if not -1 <= self.max_depth < 2 ** 31:
                self.fail(f"'max_depth' of {props.label} must be -1 (unbounded) or in "
                          f"[0, 2^31), got {self.max_depth}", node.line)
            rr_depth = props.integer("rr_depth", 5)   # accepted; no Russian roulette here
            if rr_depth <= 0:
                self.fail(f"'rr_depth' of {props.label} must be positive, got {rr_depth}",
                          node.line)
            props.finish()
        else:
            props.finish(unsupported=("emitter_samples", "bsdf_samples", "shading_samples"))

    def read_sensor(self, node: _Node) -> Sensor:
        _, label = self.plugin(node, ("perspective",))
        props, nested = self.split(node, label)
        fov = props.float("fov", required=True)
        if not 0.0 < fov < 180.0:
            self.fail(f"'fov' of {label} must be in (0, 180) degrees, got {fov:g}", node.line)
        fov_axis = props.string("fov_axis", "x")
        if fov_axis not in _FOV_AXES:
            self.fail(f"'fov_axis' of {label} must be one of {', '.join(_FOV_AXES)}, "
                      f"got {_show(fov_axis)}", node.line)
        props.float("near_clip")   # accepted: nothing here is clipped
        props.float("far_clip")
        to_world = props.transform()
        if to_world is None:
            to_world = tf.identity()
        # Mitsuba refuses scale (and shear) in a camera's to_world, with this tolerance.
        lin = to_world[:3, :3]
        if np.abs(lin @ lin.T - np.eye(3)).max() > 1e-3:
            self.fail(f"the to_world of {label} must be a rotation (and translation), "
                      "without scale or shear", node.line)
        props.finish(unsupported=("focal_length",))

        spp, width, height = 4, 768, 576
        seen = set()
        for child in nested:
            if child.tag in seen or child.tag not in ("sampler", "film"):
                self.fail(f"unsupported element <{child.tag}> in {label}", child.line)
            seen.add(child.tag)
            if child.tag == "sampler":
                sp = self.leaf(child, self.plugin(child, ("independent",))[1])
                spp = sp.integer("sample_count", 4)
                sp.integer("seed")   # accepted: the renderer seeds itself
                sp.finish()
                if not 1 <= spp <= MAX_SPP:
                    self.fail(f"sample_count {spp} is outside [1, {MAX_SPP}]", child.line)
            else:
                width, height = self.read_film(child)
        return Sensor(to_world=to_world, fov=fov, fov_axis=fov_axis, width=width,
                      height=height, spp=spp)

    def read_film(self, node: _Node) -> tuple[int, int]:
        _, label = self.plugin(node, ("hdrfilm",))
        props, nested = self.split(node, label)
        width = props.integer("width", 768)
        height = props.integer("height", 576)
        props.string("pixel_format")   # accepted: the output is always RGB
        props.finish()
        if width < 1 or height < 1 or width * height > MAX_PIXELS:
            self.fail(f"film size {width}x{height} is not allowed (each side at least 1, "
                      f"at most {MAX_PIXELS} pixels)", node.line)
        # Mitsuba's default filter is a Gaussian; this renderer has box-filtered pixels
        # only, so the only filter a file may name is the box.
        for i, child in enumerate(nested):
            if child.tag != "rfilter" or i > 0:
                self.fail(f"unsupported element <{child.tag}> in {label}", child.line)
            self.leaf(child, self.plugin(child, ("box",))[1]).finish()
        return width, height

    # -- materials

    def read_bsdf(self, node: _Node) -> Material:
        kind, label = self.plugin(node, ("diffuse", "twosided"))
        props, nested = self.split(node, label)
        if kind == "diffuse":
            reflectance = props.color("reflectance", 0.5, upper=1.0)
            props.finish()
            for child in nested:
                self.fail(f"unsupported element <{child.tag}> in {label}", child.line)
            return Material(reflectance=reflectance)
        props.finish()
        if len(nested) != 1 or nested[0].tag != "bsdf":
            self.fail(f"{label} must contain exactly one <bsdf type='diffuse'>",
                      (nested[1] if len(nested) > 1 else node).line)
        self.plugin(nested[0], ("diffuse",), " inside <bsdf type='twosided'>")
        inner = self.read_bsdf(nested[0])
        return Material(reflectance=inner.reflectance, twosided=True)

    def top_level_bsdf(self, node: _Node) -> None:
        material = self.read_bsdf(node)
        bsdf_id = self.attrs(node, ("type",), ("id", "name")).get("id")
        if bsdf_id is not None:
            if bsdf_id in self.bsdf_ids:
                self.fail(f"duplicate bsdf id {_show(bsdf_id)}", node.line)
            self.bsdf_ids[bsdf_id] = len(self.materials)
            material.name = bsdf_id
        self.materials.append(material)

    # -- shapes and lights

    def read_shape(self, node: _Node) -> None:
        kind, label = self.plugin(node, ("rectangle", "cube", "obj", "ply"))
        props, nested = self.split(node, label)
        to_world = props.transform()
        if to_world is None:
            to_world = tf.identity()
        flip = props.boolean("flip_normals", False)
        filename = None
        if kind in ("obj", "ply"):
            filename = props.string("filename", required=True)
            props.boolean("face_normals", False)   # accepted: shading is always per face
        props.finish()

        material: int | tuple[str, int] | None = None
        radiance = None
        for child in nested:
            if child.tag in ("bsdf", "ref") and material is not None:
                self.fail(f"more than one bsdf in {label}", child.line)
            if child.tag == "bsdf":
                material = len(self.materials)
                self.materials.append(self.read_bsdf(child))
            elif child.tag == "ref":
                self.childless(child)
                material = (self.attrs(child, ("id",), ("name",))["id"], child.line)
            elif child.tag == "emitter":
                if radiance is not None:
                    self.fail(f"more than one emitter in {label}", child.line)
                ep = self.leaf(child, self.plugin(child, ("area",), " inside a <shape>")[1])
                radiance = ep.color("radiance", 1.0)
                ep.finish()
            else:
                self.fail(f"unsupported element <{child.tag}> in {label}", child.line)
        if material is None:
            if self.default_material is None:
                self.default_material = len(self.materials)
                self.materials.append(Material(reflectance=np.full(3, 0.5)))
            material = self.default_material

        if filename is None:
            verts, quads = ((_RECT_VERTS, _RECT_QUADS) if kind == "rectangle" else
                            (_CUBE_VERTS, _CUBE_QUADS))
            # Mitsuba orients these by the inverse-transposed local normal, which a
            # mirroring to_world turns against the winding: reverse it then.
            mirrored = np.linalg.det(to_world[:3, :3]) < 0
            self.add_quads(tf.transform_points(to_world, verts), quads, mirrored != flip,
                           material, radiance)
            return
        mesh_path = os.path.join(self.base_dir or "", filename)
        try:
            tris = meshes.load_obj(mesh_path) if kind == "obj" else meshes.load_ply(mesh_path)
        except OSError as e:
            self.fail(f"cannot read mesh file {_show(filename)}: {e.strerror or e}", node.line)
        # A mesh keeps the winding of its file (Mitsuba's meshes do not reorient under a
        # mirroring to_world); flip_normals reverses it.
        _transform_in_place(to_world, tris)
        if flip:
            tris = tris[:, [0, 2, 1]]
        self.add_triangles(tris, material, radiance)

    def add_quads(self, verts: np.ndarray, quads: np.ndarray, reverse: bool,
                  material, radiance: np.ndarray | None) -> None:
        """Add parallelogram faces (two triangles each, one light each if emissive); a face
        with a degenerate triangle is dropped whole, light included."""
        if reverse:
            quads = quads[:, [0, 3, 2, 1]]
        tris = verts[quads[:, [0, 1, 2, 0, 2, 3]]].reshape(-1, 3, 3)
        ok = _nondegenerate(tris).reshape(-1, 2).all(axis=1)
        self.skipped += 2 * int((~ok).sum())
        quads = quads[ok]
        tri_light = np.full(2 * len(quads), -1, np.int32)
        if radiance is not None:
            p = verts[quads[:, 0]]
            tri_light = self.add_lights(LIGHT_PARALLELOGRAM, len(p), radiance,
                                        (p, verts[quads[:, 1]] - p,
                                         verts[quads[:, 3]] - p)).repeat(2)
        self.chunks.append((tris.reshape(-1, 2, 3, 3)[ok].reshape(-1, 3, 3), material,
                            tri_light))

    def add_triangles(self, tris: np.ndarray, material, radiance: np.ndarray | None) -> None:
        ok = _nondegenerate(tris)
        self.skipped += int((~ok).sum())
        if not ok.all():   # (a copy of every triangle only where some are dropped)
            tris = tris[ok]
        tri_light = np.full(len(tris), -1, np.int32)
        if radiance is not None:   # one light a triangle of this chunk, in order
            tri_light = self.add_lights(LIGHT_TRIANGLE, len(tris), radiance, len(self.chunks))
        self.chunks.append((tris, material, tri_light))

    def add_lights(self, kind: int, n: int, emission, corners: tuple | int) -> np.ndarray:
        """Append n lights, given their corners and edges (p, e1, e2), or the index of the
        chunk whose triangles they are; their indices."""
        self.lights.append((kind, n, emission, corners))
        self.num_lights += n
        return np.arange(self.num_lights - n, self.num_lights, dtype=np.int32)

    def read_point_emitter(self, node: _Node) -> None:
        hint = (" (an area emitter must be inside a <shape>)"
                if node.attrs.get("type") == "area" else "")
        props = self.leaf(node, self.plugin(node, ("point",), hint)[1])
        position = props.point("position")
        to_world = props.transform()
        intensity = props.color("intensity", 1.0)
        props.finish()
        if position is not None and to_world is not None:
            self.fail(f"{props.label} takes 'position' or 'to_world', not both", node.line)
        p = (position if position is not None else
             to_world[:3, 3] if to_world is not None else np.zeros(3))
        z = np.zeros((1, 3))
        self.add_lights(LIGHT_POINT, 1, intensity, (p.reshape(1, 3), z, z))

    # -- result

    def material_index(self, material: int | tuple[str, int]) -> int:
        """A shape's material: an index, or a <ref> (id, line), which may name a later bsdf."""
        if isinstance(material, tuple):
            ref_id, line = material
            if ref_id not in self.bsdf_ids:
                self.fail(f"<ref> to unknown bsdf id {_show(ref_id)}", line)
            return self.bsdf_ids[ref_id]
        return material

    def assemble(self) -> Scene:
        tri_material = [np.full(len(tris), self.material_index(material), np.int32)
                        for tris, material, _ in self.chunks]
        # The triangles first, then the chunks let go (each array is held once from here),
        # then the lights' columns filled in place, a mesh's triangle lights from the
        # concatenated triangles: the peak is about the scene's own arrays.
        chunks, self.chunks = self.chunks, []
        triangles = np.concatenate([np.zeros((0, 3, 3))] + [c[0] for c in chunks])
        tri_light = np.concatenate([np.zeros(0, np.int32)] + [c[2] for c in chunks])
        starts = np.cumsum([0] + [len(c[0]) for c in chunks])
        del chunks
        n = self.num_lights
        kind = np.empty(n, np.int32)
        p, e1, e2, emission = (np.empty((n, 3)) for _ in range(4))
        start = 0
        for k, count, radiance, corners in self.lights:
            rows = slice(start, start + count)
            kind[rows] = k
            emission[rows] = radiance
            if isinstance(corners, int):
                t = triangles[starts[corners]:starts[corners + 1]]
                p[rows] = t[:, 0]
                np.subtract(t[:, 1], t[:, 0], out=e1[rows])
                np.subtract(t[:, 2], t[:, 0], out=e2[rows])
            else:
                p[rows], e1[rows], e2[rows] = corners
            start += count
        self.lights = []
        return Scene(
            path=self.path, sensor=self.sensor, integrator=self.integrator,
            max_depth=self.max_depth, hide_emitters=self.hide_emitters,
            materials=self.materials, triangles=triangles,
            tri_material=np.concatenate([np.zeros(0, np.int32)] + tri_material),
            tri_light=tri_light,
            lights=Lights(type=kind, p=p, e1=e1, e2=e2, emission=emission),
            skipped_degenerate=self.skipped)


def _nondegenerate(tris: np.ndarray) -> np.ndarray:
    """(T,) mask of the triangles with finite vertices and a non-zero area, both in
    float64 and after rounding to float32 (the device's copy, where a sliver can
    collapse or a huge coordinate overflow)."""
    ok = np.empty(len(tris), bool)
    # In blocks, so that a mesh's temporaries (its float32 copy, edges, normals) are a
    # block's, not the mesh's.
    with np.errstate(all="ignore"):
        for a in range(0, len(tris), _BLOCK):
            t64 = tris[a:a + _BLOCK]
            t32 = t64.astype(np.float32)
            good = np.isfinite(t64).all(axis=(1, 2)) & np.isfinite(t32).all(axis=(1, 2))
            for t in (t64, t32):
                n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
                good &= np.isfinite(n).all(axis=1) & (n != 0).any(axis=1)
            ok[a:a + _BLOCK] = good
    return ok


def _transform_in_place(m: np.ndarray, tris: np.ndarray) -> None:
    """tris (T, 3, 3) float64 = transform_points(m, tris), block by block in place (the
    same values, without a second copy of a mesh's triangles)."""
    with np.errstate(all="ignore"):
        for a in range(0, len(tris), _BLOCK):
            block = tris[a:a + _BLOCK]
            block[...] = tf.transform_points(m, block.reshape(-1, 3)).reshape(block.shape)
