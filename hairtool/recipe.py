"""The groom recipe: every setting of ``hairtool bake``, read from TOML.

One frozen dataclass per recipe section (:class:`Density`, :class:`Children`, :class:`Weights`,
:class:`Interpolation`, :class:`Clumps`, :class:`Deviations`, :class:`Widths`, :class:`Output`,
:class:`LodLevel` per ``[[lod]]`` table, :class:`Preview`, :class:`Simulate`) and :class:`Recipe`
holding them all.

``schemas/recipe.schema.json`` (JSON Schema draft 2020-12) is the single source of truth: it holds
every key's type, bounds, default, units (``x-units``) and doc line. The dataclass defaults are read
from it, the reference ``docs/recipe.md`` is generated from it (:func:`recipe_reference_markdown`),
and every recipe is validated against it before any dataclass is built. Rules that a schema cannot
say well (ramp and LOD order, a map for ``source = "image"``, finite numbers) are checked here, after
the schema. Every broken rule is reported at once, one line each, naming the file, the key and the
rule: ``recipe.toml: [deviations].stray_fraction: 1.5 is greater than the maximum of 1``.

Paths of images (keys marked ``x-path`` in the schema) are stored absolute: a relative path in a
recipe file resolves against the file's folder, one given as an override against the working folder.

Regenerate the reference with ``python -m hairtool.recipe > docs/recipe.md``.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import json
import math
import os
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import jsonschema
from jsonschema.protocols import Validator

from hairtool.errors import EXIT_USAGE, InputError, UsageError
from hairtool.resources import schemas_dir

#: Where the schema lives (the repository's ``schemas/`` folder, or its copy in a wheel).
SCHEMA_PATH = schemas_dir() / "recipe.schema.json"

#: What an error names as the file when there is none (all defaults, or overrides only).
DEFAULTS_SOURCE = "<default recipe>"

#: A JSON-ish key path into a recipe: section, then keys and list indices (``("lod", 2, "fraction")``).
KeyPath = tuple[str | int, ...]

_ITEMS = "[]"  # path element standing for "every item of this array" in schema paths


class RecipeError(InputError):
    """The recipe is unreadable or breaks a rule (exit 3; exit 2 where every broken rule comes from a
    flag: ``--set``, ``--children``, ``--seed``, a Python override). ``issues`` holds one
    :class:`RecipeIssue` each."""


@dataclass(frozen=True)
class RecipeIssue:
    """One broken rule: ``file: key: message`` (key like ``[[lod]][2].fraction``), rule like ``maximum``."""

    file: str
    key: str
    rule: str
    message: str
    value: Any = None
    severity: str = "error"

    def __str__(self) -> str:
        return f"{self.file}: {self.key}: {self.message}" if self.key else f"{self.file}: {self.message}"

    def to_json(self) -> dict:
        return {
            "severity": self.severity,
            "rule": self.rule,
            "file": self.file,
            "key": self.key,
            "message": self.message,
            "value": _json_safe(self.value),
        }


# ----------------------------------------------------------------------------------------------------
# The schema


@functools.cache
def recipe_schema() -> dict:
    """The recipe's JSON Schema (``schemas/recipe.schema.json``), parsed once."""
    try:
        return json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    except OSError as exc:  # a packaging bug, not bad input: let it surface as an internal error
        raise RuntimeError(f"the recipe schema {SCHEMA_PATH} is missing from the installation") from exc


def _is_int(checker: Any, instance: Any) -> bool:
    """Integers are ints (not bools, not floats such as 5.0): ``count = 5e3`` is an error, not 5000."""
    return isinstance(instance, int) and not isinstance(instance, bool)


_RecipeValidator = jsonschema.validators.extend(
    jsonschema.Draft202012Validator,
    type_checker=jsonschema.Draft202012Validator.TYPE_CHECKER.redefine("integer", _is_int),
)


@functools.cache
def _validator() -> Validator:
    schema = recipe_schema()
    jsonschema.Draft202012Validator.check_schema(schema)
    return _RecipeValidator(schema)


def _subschema(path: Iterable[str | int]) -> dict:
    """The schema of one key path (``_ITEMS`` or an int for an array item)."""
    node = recipe_schema()
    for part in path:
        if node.get("type") != "array":
            node = node["properties"][part]
        elif "prefixItems" in node:
            node = node["prefixItems"][part]
        else:
            node = node["items"]
    return node


def _sections() -> list[str]:
    return list(recipe_schema()["properties"])


# ----------------------------------------------------------------------------------------------------
# Dataclasses (defaults read from the schema)


#: The dataclass of each table, by schema path (``_ITEMS`` for the tables of an array).
_CLASSES: dict[tuple[str, ...], type] = {}


def _table_of(*path: str):
    """Register a dataclass as what the table at ``path`` becomes (classes of nested tables first)."""

    def register(cls: type) -> type:
        _CLASSES[path] = cls
        return cls

    return register


def _to_value(value: Any, schema: dict, path: KeyPath) -> Any:
    """A validated JSON-ish value as a dataclass field holds it: float, int, str, bool, tuple, dataclass."""
    cls = _CLASSES.get(tuple(_ITEMS if isinstance(p, int) else p for p in path))
    if cls is not None:
        props = schema["properties"]
        return cls(**{k: _to_value(v, props[k], (*path, k)) for k, v in value.items()})
    kind = schema.get("type")
    if kind == "number":
        return float(value)
    if kind == "integer":
        return int(value)
    if kind == "boolean":
        return bool(value)
    if kind == "string":
        return str(value)
    if kind == "array":
        if "prefixItems" in schema:
            return tuple(
                _to_value(v, s, (*path, i)) for i, (v, s) in enumerate(zip(value, schema["prefixItems"]))
            )
        return tuple(_to_value(v, schema["items"], (*path, i)) for i, v in enumerate(value))
    raise TypeError(f"no conversion for schema type {kind!r} at {path}")  # a schema/code mismatch


def _default(*path: str) -> Any:
    """The schema's default of one key, as the dataclass holds it (immutable: tuples, frozen dataclasses)."""
    schema = _subschema(path)
    return _to_value(schema["default"], schema, path)


DensitySource = Literal["guides", "uniform", "image", "primvar"]
DensityRegion = Literal["guides", "everywhere"]
Placement = Literal["stratified", "random"]
CurveType = Literal["bspline", "linear"]


@_table_of("density", "masks", _ITEMS)
@dataclass(frozen=True)
class DensityMask:
    """One ``[[density.masks]]`` table, multiplied into the density: exactly one of image or primvar."""

    image: str = _default("density", "masks", _ITEMS, "image")  # absolute path, or ""
    primvar: str = _default("density", "masks", _ITEMS, "primvar")
    invert: bool = _default("density", "masks", _ITEMS, "invert")


@_table_of("density")
@dataclass(frozen=True)
class Density:
    """``[density]``: where hair grows on the scalp and how densely (see docs/recipe.md)."""

    source: DensitySource = _default("density", "source")  # noqa: RUF009 (an immutable str)
    value: float = _default("density", "value")  # hairs per scene unit²; 0: from children.count
    image: str = _default("density", "image")  # absolute path, or ""
    primvar: str = _default("density", "primvar")
    masks: tuple[DensityMask, ...] = _default("density", "masks")
    region: DensityRegion = _default("density", "region")  # noqa: RUF009 (an immutable str)
    region_margin: float = _default("density", "region_margin")  # × mean guide root spacing
    map_resolution: int = _default("density", "map_resolution")  # texels per side


@_table_of("children")
@dataclass(frozen=True)
class Children:
    """``[children]``: how many children and where their roots go."""

    count: int = _default("children", "count")  # 0: density × area
    placement: Placement = _default("children", "placement")  # noqa: RUF009 (an immutable str)
    seed: int = _default("children", "seed")


@_table_of("weights")
@dataclass(frozen=True)
class Weights:
    """``[weights]``: which guides a child blends (multi-strand interpolation)."""

    neighbours: int = _default("weights", "neighbours")  # candidate guides per child
    per_group: bool = _default("weights", "per_group")


@_table_of("interpolation")
@dataclass(frozen=True)
class Interpolation:
    """``[interpolation]``: mix of multi-strand (0) and clump (1) interpolation, constant or mapped."""

    combination: float = _default("interpolation", "combination")
    combination_image: str = _default("interpolation", "combination_image")  # absolute path, or ""
    combination_primvar: str = _default("interpolation", "combination_primvar")


@_table_of("clumps")
@dataclass(frozen=True)
class Clumps:
    """``[clumps]``: clump centres and the clump radius along the strand."""

    count: int = _default("clumps", "count")  # 0: one clump per guide
    #: ((s, scale), ...): s from 0 to 1 strictly increasing; scale × the child's root offset
    radius_profile: tuple[tuple[float, float], ...] = _default("clumps", "radius_profile")


@_table_of("deviations")
@dataclass(frozen=True)
class Deviations:
    """``[deviations]``: per-child smooth noise, growing as s^power to ``amplitude`` at the tip; strays."""

    amplitude: float = _default("deviations", "amplitude")  # × strand length, at the tip
    power: float = _default("deviations", "power")
    modes: int = _default("deviations", "modes")
    stray_fraction: float = _default("deviations", "stray_fraction")
    stray_amplitude: float = _default("deviations", "stray_amplitude")  # × amplitude
    stray_width: float = _default("deviations", "stray_width")  # × width


@_table_of("widths")
@dataclass(frozen=True)
class Widths:
    """``[widths]``: diameters, root to tip."""

    root: float = _default("widths", "root")  # millimetres (diameter)
    tip_ratio: float = _default("widths", "tip_ratio")  # × root diameter
    taper_power: float = _default("widths", "taper_power")
    random_scale: float = _default("widths", "random_scale")  # log-normal sigma


@_table_of("output")
@dataclass(frozen=True)
class Output:
    """``[output]``: what the final hair is written as."""

    curve_type: CurveType = _default("output", "curve_type")  # noqa: RUF009 (an immutable str)
    points_per_child: int = _default("output", "points_per_child")
    float64: bool = _default("output", "float64")
    chunk_children: int = _default("output", "chunk_children")
    prim: str = _default("output", "prim")


@_table_of("lod", _ITEMS)
@dataclass(frozen=True)
class LodLevel:
    """One ``[[lod]]`` table. Levels: first fraction 1, fractions non-increasing, distances increasing."""

    fraction: float = _default("lod", _ITEMS, "fraction")  # of the children, in (0, 1]
    points: int = _default("lod", _ITEMS, "points")
    width_scale: float = _default("lod", _ITEMS, "width_scale")  # 0: automatic, 1/fraction
    distance: float = _default("lod", _ITEMS, "distance")  # scene units (camera distance)
    density_image: str = _default("lod", _ITEMS, "density_image")  # absolute path, or ""
    width_image: str = _default("lod", _ITEMS, "width_image")  # absolute path, or ""


@_table_of("preview")
@dataclass(frozen=True)
class Preview:
    """``[preview]``: the preview render of the bake. ``hairtool preview`` reads it from the recipe the
    bake recorded (flags and ``--set`` over it, it over the defaults; ``--resolution`` over the stage's
    ``UsdRender.Settings`` over it), through the preview's own checks (docs/preview.md, "Settings")."""

    resolution: tuple[int, int] = _default("preview", "resolution")  # pixels (width, height)
    samples: int = _default("preview", "samples")  # n: n × n samples per pixel


@_table_of("simulate")
@dataclass(frozen=True)
class Simulate:
    """``[simulate]``: strand material and solver settings of ``hairtool simulate`` (docs/simulate.md),
    the defaults of :class:`hairtool.sim.Material` (``radius`` here in millimetres, there in scene
    units); a guides prim's ``HairtoolStrandMaterialAPI`` attributes, where authored, override them."""

    radius: float = _default("simulate", "radius")  # millimetres (radius): the collision margin
    density: float = _default("simulate", "density")  # kg/m^3
    young_modulus: float = _default("simulate", "young_modulus")  # Pa
    stretch_compliance: float = _default("simulate", "stretch_compliance")  # m/N; 0: inextensible
    bend_compliance_scale: float = _default("simulate", "bend_compliance_scale")  # x physical
    shape_stiffness: float = _default("simulate", "shape_stiffness")  # 0..1 per substep
    damping: float = _default("simulate", "damping")  # 1/s
    friction: float = _default("simulate", "friction")  # Coulomb coefficient
    substeps: int = _default("simulate", "substeps")  # per output frame
    iterations: int = _default("simulate", "iterations")  # per substep
    clamp_root: bool = _default("simulate", "clamp_root")
    rate: float = _default("simulate", "rate")  # substeps per second; 0: ``substeps`` per frame


@_table_of()
@dataclass(frozen=True)
class Recipe:
    """A whole, validated recipe: one field per section, named as in the TOML file."""

    density: Density = Density()
    children: Children = Children()
    weights: Weights = Weights()
    interpolation: Interpolation = Interpolation()
    clumps: Clumps = Clumps()
    deviations: Deviations = Deviations()
    widths: Widths = Widths()
    output: Output = Output()
    lod: tuple[LodLevel, ...] = _default("lod")
    preview: Preview = Preview()
    simulate: Simulate = Simulate()


# ----------------------------------------------------------------------------------------------------
# Public API


def load_recipe(
    path: str | os.PathLike[str] | None = None,
    overrides: Mapping[str, Any] | None = None,
    *,
    check_files: bool = True,
) -> Recipe:
    """Read, override, validate and build a recipe.

    ``path`` is a TOML file (None: every default). ``overrides`` maps dotted keys to values
    (``{"children.count": 5000, "lod.1.distance": 20.0}``; a number indexes an array) and is applied
    before validation, so overridden values are checked like the file's. With ``check_files``, image
    paths must name existing files. Raises :class:`RecipeError` listing every broken rule.
    """
    if path is None:
        source, raw, base = DEFAULTS_SOURCE, {}, Path.cwd()
    else:
        source, base = str(path), Path(path).resolve().parent
        try:
            with open(path, "rb") as f:
                raw = tomllib.load(f)
        except OSError as exc:
            raise RecipeError(
                f"{source}: cannot read the recipe: {exc.strerror or exc}",
                [RecipeIssue(source, "", "readable", f"cannot read the recipe: {exc.strerror or exc}")],
            ) from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise RecipeError(
                f"{source}: not valid TOML: {exc}",
                [RecipeIssue(source, "", "toml-syntax", f"not valid TOML: {exc}")],
            ) from None
    override_paths: list[KeyPath] = []
    for key, value in (overrides or {}).items():
        override_paths.append(_apply_override(raw, key, _plain(value), source))
    return _build(raw, source=source, base=base, override_paths=override_paths, check_files=check_files)


def recipe_from_dict(
    data: Mapping[str, Any],
    *,
    source: str = "<recipe>",
    base_dir: str | os.PathLike[str] | None = None,
) -> Recipe:
    """A validated recipe from a dict such as :func:`recipe_to_dict` wrote (e.g. the one a bake recorded).

    ``source`` names the place in error messages (``"groom_bake.usdc:/Groom/bake.recipe"``); relative
    image paths resolve against ``base_dir`` (default: the working folder). Image files are not
    required to exist (re-interpolating a bake does not read them).
    """
    raw = _plain(data)
    base = Path(base_dir).resolve() if base_dir is not None else Path.cwd()
    return _build(raw, source=source, base=base, override_paths=[], check_files=False)


def recipe_to_dict(recipe: Recipe) -> dict[str, Any]:
    """Every key of ``recipe`` (defaults included) as plain JSON types, sections in schema order.

    Also takes one section's dataclass (``recipe_to_dict(recipe.deviations)``).
    """

    def plain(value: Any) -> Any:
        if dataclasses.is_dataclass(value):
            return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        return value

    return plain(recipe)


def parse_set_option(text: str) -> tuple[str, Any]:
    """``--set KEY=VALUE`` → ``(key, value)``; VALUE is parsed as TOML.

    ``deviations.amplitude=0.05`` → ``("deviations.amplitude", 0.05)``; ``lod.1.points=8``;
    ``'clumps.radius_profile=[[0, 1], [1, 0.5]]'``. A value that is not TOML and does not start like a
    TOML string, array or table is taken as a bare string (``density.source=image``,
    ``density.image=maps/density.exr``; ``density.image=`` is ""). Raises :class:`RecipeError` on a
    malformed option.
    """
    example = "expected KEY=VALUE with a dotted KEY, e.g. --set deviations.amplitude=0.05"
    if "=" not in text:
        _raise_set(text, f"no '=': {example}")
    key, value_text = (part.strip() for part in text.split("=", 1))
    if not key:
        _raise_set(text, f"no key before '=': {example}")
    if not _KEY_RE.fullmatch(key):
        _raise_set(text, f"{key!r} is not a dotted key (names of letters, digits, _ and -, or array indices)")
    try:
        value = tomllib.loads(f"value = {value_text}")["value"]
    except tomllib.TOMLDecodeError as exc:
        if value_text[:1] in ("[", "{", '"', "'"):
            _raise_set(text, f"the value {value_text!r} is not a TOML value ({exc})")
        value = value_text  # a bare word or path; an empty value is "" (what the shell makes of key="")
    return key, value


def cli_overrides(
    children: int | None = None, seed: int | None = None, set_options: Sequence[str] = ()
) -> dict[str, Any]:
    """The overrides of the bake CLI: ``--children N``, ``--seed S`` and every ``--set KEY=VALUE``.

    A later ``--set`` of the same key wins; ``--children``/``--seed`` together with a ``--set`` of the
    same key is a :class:`~hairtool.errors.UsageError` (exit 2).
    """
    overrides: dict[str, Any] = {}
    for text in set_options:
        key, value = parse_set_option(text)
        overrides[key] = value
    for flag, key, value in (("--children", "children.count", children), ("--seed", "children.seed", seed)):
        if value is None:
            continue
        if key in overrides:
            raise UsageError(f"{flag} {value} and --set {key}={overrides[key]!r} both set {key}: give one")
        overrides[key] = value
    return overrides


# ----------------------------------------------------------------------------------------------------
# Overrides

_KEY_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*(\.([A-Za-z_][A-Za-z0-9_-]*|[0-9]+))*")


def _raise_set(text: str, why: str) -> None:
    message = f"--set {text!r}: {why}"
    error = RecipeError(message, [RecipeIssue("--set", "", "set-syntax", message, text)])
    error.exit_code = EXIT_USAGE  # a malformed flag: a usage error, not a bad recipe file
    raise error


def _plain(value: Any) -> Any:
    """Overrides and dicts as JSON types: tuples → lists, mappings → dicts, paths → str, numpy → Python."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return recipe_to_dict(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if hasattr(value, "item") and callable(value.item):  # numpy scalars
        return value.item()
    return value


def _apply_override(raw: dict, key: str, value: Any, source: str) -> KeyPath:
    """Set dotted ``key`` in ``raw`` (creating tables on the way); the key path it set."""

    def fail(why: str) -> None:
        message = f"{source}: override {key!r}: {why}"
        error = RecipeError(
            message, [RecipeIssue(source, "", "override-key", f"override {key!r}: {why}", value)]
        )
        error.exit_code = EXIT_USAGE  # a flag's key: a usage error
        raise error

    if not isinstance(key, str) or not _KEY_RE.fullmatch(key):
        fail("is not a dotted key such as 'children.count'")
    parts: list[str | int] = [int(p) if p.isdigit() else p for p in key.split(".")]
    node: Any = raw
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = _key_text(tuple(parts[:depth])) or "the top level"
        if isinstance(part, int):
            if not isinstance(node, list):
                fail(f"{where} is not an array, so [{part}] cannot index it")
            if part >= len(node):
                entries = f"{len(node)} entr{'y' if len(node) == 1 else 'ies'}"
                fail(f"{where} has {entries}, so there is no [{part}] (indices count from 0)")
        elif not isinstance(node, dict):
            fail(f"{where} is {node!r}, not a table, so it has no key {part!r}")
        if last:
            node[part] = value
        else:
            if isinstance(node, dict) and part not in node:
                # a missing table or array starts as its default (``lod.0.points=8`` without [[lod]])
                try:
                    node[part] = copy.deepcopy(_subschema(parts[: depth + 1]).get("default", {}))
                except (KeyError, IndexError, TypeError):  # not a known key: the schema will report it
                    node[part] = {}
            node = node[part]
    return tuple(parts)


# ----------------------------------------------------------------------------------------------------
# Validation and building


def _build(raw: Any, *, source: str, base: Path, override_paths: list[KeyPath], check_files: bool) -> Recipe:
    issues = _schema_issues(raw)
    bad_paths = {path for path, *_ in issues}
    issues += [i for i in _finite_issues(raw) if not any(_prefix(p, i[0]) for p in bad_paths)]
    # The rules beyond the schema read values of the schema's types: check the sections that passed it.
    broken = {path[0] for path, *_ in issues if path} | ({"*"} if any(not p for p, *_ in issues) else set())
    if "*" not in broken:
        issues += _rule_issues(raw, broken)
        written = _resolve_paths(raw, base, override_paths)
        if check_files:
            issues += _file_issues(raw, written, broken)
    if issues:
        _raise(issues, source, override_paths)
    _inherit_points(raw)
    return _to_value(raw, recipe_schema(), ())


def _inherit_points(raw: dict) -> None:
    """LOD levels that do not set ``points`` take ``output.points_per_child`` where the recipe sets it
    (so ``--set output.points_per_child=32`` gives 32 points at full detail, not the level default)."""
    points = raw.get("output", {}).get("points_per_child")
    if points is None:
        return
    if "lod" not in raw:  # the default levels, less the points they spell out
        raw["lod"] = [
            {k: v for k, v in level.items() if k != "points"} for level in _subschema(("lod",))["default"]
        ]
    for level in raw["lod"]:
        level.setdefault("points", points)


def _raise(issues: list[tuple], source: str, override_paths: list[KeyPath]) -> None:
    order = {name: i for i, name in enumerate(_sections())}

    def sort_key(issue: tuple) -> tuple:
        path = issue[0]
        head = order.get(path[0], len(order)) if path else -1
        return (head, tuple(f"{p:09d}" if isinstance(p, int) else p for p in path[1:]), issue[2])

    found = []
    from_flags = True  # every issue comes from a flag or --set: a usage error (exit 2)
    for path, rule, message, value in sorted(issues, key=sort_key):
        origin = next((p for p in override_paths if _prefix(p, path) or _prefix(path, p)), None)
        if origin is not None:
            message += f" (from override {'.'.join(str(p) for p in origin)})"
        from_flags = from_flags and origin is not None
        found.append(
            RecipeIssue(source, _key_text(path[:-1] if rule == "unknown-key" else path), rule, message, value)
        )
    lines = [str(i) for i in found]
    text = (
        lines[0]
        if len(lines) == 1
        else f"{source}: {len(lines)} errors in the recipe:\n  " + "\n  ".join(lines)
    )
    error = RecipeError(text, found)
    if from_flags and found:
        error.exit_code = EXIT_USAGE
    raise error


def _prefix(short: KeyPath, long: KeyPath) -> bool:
    return long[: len(short)] == short


def _key_text(path: KeyPath) -> str:
    """A key path as errors spell it: ``("lod", 2, "fraction")`` is ``[[lod]][2].fraction``."""
    if not path:
        return ""
    head = path[0]
    is_array = head in recipe_schema()["properties"] and _subschema([head]).get("type") == "array"
    text = f"[[{head}]]" if is_array else f"[{head}]"
    for part in path[1:]:
        text += f"[{part}]" if isinstance(part, int) else f".{part}"
    return text


def _schema_issues(raw: Any) -> list[tuple]:
    """(path, rule, message, value) per schema error; an unknown key's path ends with the key itself."""
    issues = []
    for error in _validator().iter_errors(raw):
        path = tuple(error.absolute_path)
        if error.validator == "additionalProperties":
            known = list(error.schema.get("properties", {}))
            for extra in sorted(set(error.instance) - set(known)):
                issues.append(
                    ((*path, extra), "unknown-key", _unknown_key_message(path, extra, known, error), extra)
                )
        elif error.validator == "minItems":
            count, need = len(error.instance), error.validator_value
            message = f"{_short(error.instance)} has {count} entries but needs at least {need}"
            issues.append((path, "min-items", message, error.instance))
        else:
            rule = re.sub(r"(?<!^)(?=[A-Z])", "-", str(error.validator)).lower()
            issues.append((path, rule, error.message, error.instance))
    return issues


def _unknown_key_message(path: KeyPath, extra: str, known: list[str], error: Any) -> str:
    hint = difflib.get_close_matches(extra, known, n=1, cutoff=0.6)
    if path:
        return f"unknown key {extra!r}" + (f" (did you mean {hint[0]!r}?)" if hint else "")
    value = error.instance[extra]
    if isinstance(value, dict) or (isinstance(value, list) and value and isinstance(value[0], dict)):
        return f"unknown section [{extra}]" + (f" (did you mean [{hint[0]}]?)" if hint else "")
    homes = [s for s in known if extra in _subschema([s]).get("properties", {})]
    where = f" (did you mean {_key_text((homes[0], extra))}?)" if homes else ""
    return f"unknown top-level key {extra!r}: every key belongs to a [section]{where}"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _finite_issues(raw: Any, path: KeyPath = ()) -> Iterable[tuple]:
    """NaN and ±inf pass ``minimum``/``maximum`` in JSON Schema; no recipe number may be one."""
    if isinstance(raw, dict):
        for k, v in raw.items():
            yield from _finite_issues(v, (*path, k))
    elif isinstance(raw, list):
        for i, v in enumerate(raw):
            yield from _finite_issues(v, (*path, i))
    elif isinstance(raw, float) and not math.isfinite(raw):
        yield (path, "finite", f"{raw} is not a finite number", raw)


def _get(raw: dict, *path: str | int) -> Any:
    """A validated value, or the schema default where the recipe omits it."""
    node: Any = raw
    for part in path:
        try:
            node = node[part]
        except (KeyError, IndexError):
            return _subschema(path)["default"]
    return node


def _rule_issues(raw: dict, broken: set[str]) -> list[tuple]:
    """Rules beyond the schema, on the sections that passed it (not those in ``broken``)."""
    issues: list[tuple] = []
    if "clumps" not in broken:
        issues += _ramp_issues(_get(raw, "clumps", "radius_profile"), ("clumps", "radius_profile"))
    if "lod" not in broken:
        issues += _lod_issues([{**_default_item("lod"), **level} for level in _get(raw, "lod")])
    if "density" not in broken:
        issues += _density_issues(raw, check_count="children" not in broken)
    maps = [_get(raw, "interpolation", k) for k in ("combination_image", "combination_primvar")]
    if "interpolation" not in broken and all(maps):
        message = "is set and so is combination_primvar: give one of them"
        issues.append((("interpolation", "combination_image"), "one-map", message, maps[0]))
    return issues


def _ramp_issues(profile: list, key: KeyPath) -> list[tuple]:
    """A ramp of [s, value] pairs: s from 0 to 1, strictly increasing."""
    issues = []
    if profile[0][0] != 0:
        message = f"s = {profile[0][0]} but the profile must start at s = 0"
        issues.append(((*key, 0, 0), "ramp-order", message, profile))
    for i in range(1, len(profile)):
        s, previous = profile[i][0], profile[i - 1][0]
        if s <= previous:
            message = f"s = {s} is not greater than the previous s = {previous}: s must increase"
            issues.append(((*key, i, 0), "ramp-order", message, profile))
    if profile[-1][0] != 1:
        message = f"s = {profile[-1][0]} but the profile must end at s = 1"
        issues.append(((*key, len(profile) - 1, 0), "ramp-order", message, profile))
    return issues


def _lod_issues(levels: list[dict]) -> list[tuple]:
    """LOD levels: every child first, then fewer children (or as many) at increasing distances."""
    issues = []
    if levels[0]["fraction"] != 1:
        message = f"is {levels[0]['fraction']} but the first level must hold every child (fraction = 1)"
        issues.append((("lod", 0, "fraction"), "lod-order", message, levels[0]["fraction"]))
    for i in range(1, len(levels)):
        now, before = levels[i], levels[i - 1]
        if now["fraction"] > before["fraction"]:
            message = (
                f"{now['fraction']} is greater than the previous level's {before['fraction']}: "
                "fractions must not increase"
            )
            issues.append((("lod", i, "fraction"), "lod-order", message, now["fraction"]))
        if now["distance"] <= before["distance"]:
            message = (
                f"{now['distance']} is not greater than the previous level's {before['distance']}: "
                "distances must increase"
            )
            issues.append((("lod", i, "distance"), "lod-order", message, now["distance"]))
    return issues


def _density_issues(raw: dict, check_count: bool) -> list[tuple]:
    """The chosen source has its map; masks name one map each; a uniform density is defined."""
    issues = []
    source = _get(raw, "density", "source")
    for needed in ("image", "primvar"):
        if source == needed and not _get(raw, "density", needed):
            message = f"is empty but source = {needed!r} reads the density from it"
            issues.append((("density", needed), "source-needs-map", message, ""))
    for i, mask in enumerate(_get(raw, "density", "masks")):
        if bool(mask.get("image")) == bool(mask.get("primvar")):
            what = "both image and primvar" if mask.get("image") else "neither image nor primvar"
            message = f"sets {what}: a mask names exactly one"
            issues.append((("density", "masks", i), "one-map", message, mask))
    uniform = source == "uniform" and _get(raw, "density", "value") == 0
    if uniform and check_count and _get(raw, "children", "count") == 0:
        message = "0 with [children].count = 0 leaves a uniform density undefined: set one of them"
        issues.append((("density", "value"), "density-defined", message, 0))
    return issues


def _default_item(*path: str) -> dict:
    props = _subschema((*path, _ITEMS))["properties"]
    return {k: s["default"] for k, s in props.items()}


def _path_keys(schema: dict | None = None, path: KeyPath = ()) -> Iterable[KeyPath]:
    """Schema paths (``_ITEMS`` for array items) of every key marked ``x-path``."""
    schema = recipe_schema() if schema is None else schema
    if schema.get("x-path"):
        yield path
    for name, sub in schema.get("properties", {}).items():
        yield from _path_keys(sub, (*path, name))
    if isinstance(schema.get("items"), dict):
        yield from _path_keys(schema["items"], (*path, _ITEMS))


def _walk(raw: Any, schema_path: KeyPath, path: KeyPath = ()) -> Iterable[tuple[KeyPath, Any, Any]]:
    """(path, container, key) of each value at ``schema_path`` present in ``raw``."""
    if not schema_path:
        return
    head, rest = schema_path[0], schema_path[1:]
    keys: Iterable = range(len(raw)) if head == _ITEMS and isinstance(raw, list) else [head]
    for k in keys:
        if (isinstance(raw, dict) and k in raw) or (isinstance(raw, list) and isinstance(k, int)):
            if rest:
                yield from _walk(raw[k], rest, (*path, k))
            else:
                yield (*path, k), raw, k


def _resolve_paths(raw: dict, base: Path, override_paths: list[KeyPath]) -> dict[KeyPath, str]:
    """Make every non-empty image path absolute, in place (overridden ones against the working folder).

    Returns each changed path's text as written, for messages.
    """
    written = {}
    for schema_path in _path_keys():
        for path, container, key in _walk(raw, schema_path):
            text = container[key]
            if not isinstance(text, str) or not text:
                continue
            from_override = any(_prefix(p, path) for p in override_paths)
            folder = Path.cwd() if from_override else base
            container[key] = os.path.normpath(os.path.join(folder, os.path.expanduser(text)))
            written[path] = text
    return written


def _file_issues(raw: dict, written: dict[KeyPath, str], broken: set[str]) -> list[tuple]:
    issues = []
    for schema_path in _path_keys():
        if schema_path[0] in broken:
            continue
        for path, container, key in _walk(raw, schema_path):
            if isinstance(container[key], str) and container[key] and not os.path.isfile(container[key]):
                text = written.get(path, container[key])
                shown = repr(text) if text == container[key] else f"{text!r} ({container[key]})"
                issues.append((path, "file-exists", f"{shown} is not a file", text))
    return issues


def _json_safe(value: Any) -> Any:
    try:
        json.dumps(value, allow_nan=False)
        return value
    except (TypeError, ValueError):
        return repr(value)


# ----------------------------------------------------------------------------------------------------
# Reference documentation (docs/recipe.md)


def _toml_literal(value: Any, schema: dict | None = None) -> str:
    """A default as it would be written in TOML (numbers of ``number`` keys with a decimal point)."""
    schema = schema or {}
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float) and schema.get("type") == "number":
        return repr(float(value))
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, list):
        items = schema.get("prefixItems") or [schema.get("items") or {}] * len(value)
        return (
            "["
            + ", ".join(_toml_literal(v, s if isinstance(s, dict) else {}) for v, s in zip(value, items))
            + "]"
        )
    if isinstance(value, dict):
        props = schema.get("properties", {})
        return "{ " + ", ".join(f"{k} = {_toml_literal(v, props.get(k))}" for k, v in value.items()) + " }"
    raise TypeError(f"no TOML literal for {value!r}")


def _type_text(schema: dict, name: str = "x") -> str:
    """``integer, 16 ≤ x ≤ 8192``, ``one of "a", "b"``, ``array of [s: number, 0 ≤ s ≤ 1, ...]``."""
    kind = schema.get("type")
    if "enum" in schema:
        return "one of " + ", ".join(json.dumps(v) for v in schema["enum"])
    if kind in ("number", "integer"):
        high = schema.get("maximum")
        if "minimum" in schema or "exclusiveMinimum" in schema:
            inclusive = "minimum" in schema
            low = schema["minimum"] if inclusive else schema["exclusiveMinimum"]
            if high is None:
                return f"{kind}, {name} {'≥' if inclusive else '>'} {low}"
            return f"{kind}, {low} {'≤' if inclusive else '<'} {name} ≤ {high}"
        return kind if high is None else f"{kind}, {name} ≤ {high}"
    if kind == "string":
        return "string (file path)" if schema.get("x-path") else "string"
    if kind == "array":
        if "prefixItems" in schema:
            parts = [
                f"{s.get('title', 'x')}: {_type_text(s, s.get('title', 'x'))}" for s in schema["prefixItems"]
            ]
            return "[" + "; ".join(parts) + "]"
        items = schema.get("items") or {}
        if items.get("type") == "object":
            return "array of tables"
        return "array of " + _type_text(items)
    return str(kind)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _table(schema: dict) -> list[str]:
    lines = ["| key | type | default | units | doc |", "|---|---|---|---|---|"]
    for name, sub in schema["properties"].items():
        cells = [
            f"`{name}`",
            _type_text(sub),
            f"`{_toml_literal(sub['default'], sub)}`",
            sub.get("x-units") or "—",
            sub["description"],
        ]
        lines.append("| " + " | ".join(_cell(c) for c in cells) + " |")
    return lines


def recipe_reference_markdown() -> str:
    """The reference of every recipe key (``docs/recipe.md``), generated from the schema."""
    schema = recipe_schema()
    out = [
        "<!-- Generated from schemas/recipe.schema.json by hairtool.recipe.recipe_reference_markdown();",
        "     do not edit. Regenerate: python -m hairtool.recipe > docs/recipe.md -->",
        "",
        "# Groom recipe reference",
        "",
        schema["description"],
        "",
        "`hairtool bake` reads it; `sample_assets/example_recipe.toml` sets every key, with comments.",
        "Overrides on the command line are applied before validation and checked like the file:",
        "`--children N` sets `children.count`, `--seed S` sets `children.seed`, and `--set KEY=VALUE`",
        "(repeatable) sets any dotted key to a TOML value (`--set deviations.amplitude=0.05`,",
        "`--set lod.1.distance=20.0`: array indices count from 0; a value that is not TOML is a string).",
        "Relative image paths resolve against the recipe file's folder (overrides: the working folder).",
        "Errors name the file, the key and the rule, all at once, and exit with code 3:",
        "",
        "```",
        "recipe.toml: [deviations].stray_fraction: 1.5 is greater than the maximum of 1",
        "recipe.toml: [children]: unknown key 'cout' (did you mean 'count'?)",
        "recipe.toml: [[lod]][2].fraction: 0.6 is greater than the previous level's 0.5: fractions must not "
        "increase",
        "```",
        "",
        "The bake records the whole recipe, defaults filled in, in its output (`recipe_to_dict`), and",
        "`recipe_from_dict` reloads it. Units: — means a plain number (a fraction, a count, an exponent).",
    ]
    for name, sub in schema["properties"].items():
        is_array = sub.get("type") == "array"
        out += ["", f"## [[{name}]]" if is_array else f"## [{name}]", "", sub["description"], ""]
        if is_array:
            out += [f"Default: `{name} = {_toml_literal(sub['default'], sub)}`.", ""]
            out += _table(sub["items"])
            continue
        out += _table(sub)
        for key, item in sub["properties"].items():
            if (
                item.get("type") == "array"
                and isinstance(item.get("items"), dict)
                and "properties" in item["items"]
            ):
                out += ["", f"### [[{name}.{key}]]", "", item["items"]["description"], ""]
                out += _table(item["items"])
    return "\n".join(out) + "\n"


if __name__ == "__main__":
    print(recipe_reference_markdown(), end="")
