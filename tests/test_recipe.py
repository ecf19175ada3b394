"""The groom recipe: schema, defaults, every kind of error, overrides, round trip, paths, docs."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
import typing
from pathlib import Path

import jsonschema
import pytest
from conftest import REPO
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hairtool import recipe as rc
from hairtool.errors import EXIT_INVALID_INPUT, InputError, UsageError
from hairtool.recipe import (
    Recipe,
    RecipeError,
    cli_overrides,
    load_recipe,
    parse_set_option,
    recipe_from_dict,
    recipe_reference_markdown,
    recipe_schema,
    recipe_to_dict,
)

EXAMPLE = REPO / "sample_assets" / "example_recipe.toml"
DOCS = REPO / "docs" / "recipe.md"
SCHEMA = recipe_schema()

#: The defaults the bake code relies on (the issue's contract), written out independently of the schema.
SPEC_DEFAULTS = {
    "density": {
        "source": "guides",
        "value": 0.0,
        "image": "",
        "primvar": "",
        "masks": [],
        "region": "guides",
        "region_margin": 1.5,
        "map_resolution": 512,
    },
    "children": {"count": 10000, "placement": "stratified", "seed": 1},
    "weights": {"neighbours": 16, "per_group": True},
    "interpolation": {"combination": 0.5, "combination_image": "", "combination_primvar": ""},
    "clumps": {"count": 0, "radius_profile": [[0.0, 1.0], [1.0, 0.25]]},
    "deviations": {
        "amplitude": 0.03,
        "power": 2.0,
        "modes": 4,
        "stray_fraction": 0.01,
        "stray_amplitude": 6.0,
        "stray_width": 0.5,
    },
    "widths": {"root": 0.08, "tip_ratio": 0.25, "taper_power": 1.0, "random_scale": 0.15},
    "output": {
        "curve_type": "bspline",
        "points_per_child": 16,
        "float64": False,
        "chunk_children": 100000,
        "prim": "",
    },
    "lod": [
        {
            "fraction": 1.0,
            "points": 16,
            "width_scale": 1.0,
            "distance": 0.0,
            "density_image": "",
            "width_image": "",
        }
    ],
    "preview": {"resolution": [960, 540], "samples": 2},
    "simulate": {
        "radius": 0.04,
        "density": 1300.0,
        "young_modulus": 3000000000.0,
        "stretch_compliance": 0.0,
        "bend_compliance_scale": 1.0,
        "shape_stiffness": 0.0,
        "damping": 0.5,
        "friction": 0.3,
        "substeps": 4,
        "iterations": 1,
        "clamp_root": True,
        "rate": 0.0,
    },
}

SPEC_ENUMS = {
    ("density", "source"): (rc.DensitySource, ["guides", "uniform", "image", "primvar"]),
    ("density", "region"): (rc.DensityRegion, ["guides", "everywhere"]),
    ("children", "placement"): (rc.Placement, ["stratified", "random"]),
    ("output", "curve_type"): (rc.CurveType, ["bspline", "linear"]),
}


def write(tmp_path: Path, text: str, name: str = "recipe.toml") -> Path:
    path = tmp_path / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def load_error(tmp_path: Path, monkeypatch, text: str, **kwargs) -> RecipeError:
    """Load ``text`` as ./recipe.toml (so messages start with ``recipe.toml:``); the error it raises."""
    write(tmp_path, text)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(RecipeError) as info:
        load_recipe("recipe.toml", **kwargs)
    return info.value


def schema_leaves(schema: dict = SCHEMA, path: tuple = ()):
    """(path, schema) of every key (a table's or array-item table's property)."""
    for name, sub in schema.get("properties", {}).items():
        yield (*path, name), sub
        yield from schema_leaves(sub, (*path, name))
    items = schema.get("items")
    if isinstance(items, dict) and "properties" in items:
        yield from schema_leaves(items, (*path, "[]"))


# ----------------------------------------------------------------------------------------------------
# Schema and defaults


def test_schema_is_valid_draft_2020_12_and_closed():
    jsonschema.Draft202012Validator.check_schema(SCHEMA)
    assert SCHEMA["$schema"] == "https://json-schema.org/draft/2020-12/schema"

    def check(node: dict, where: str) -> None:
        if node.get("type") == "object" or "properties" in node:
            assert node.get("additionalProperties") is False, f"{where}: additionalProperties must be false"
        if "prefixItems" in node:
            assert node.get("items") is False, f"{where}: a fixed-length array must forbid extra items"
        for name, sub in node.get("properties", {}).items():
            check(sub, f"{where}.{name}")
        for i, sub in enumerate(node.get("prefixItems", [])):
            check(sub, f"{where}[{i}]")
        if isinstance(node.get("items"), dict):
            check(node["items"], f"{where}[]")

    check(SCHEMA, "recipe")


def test_every_key_has_default_units_and_doc():
    for path, sub in schema_leaves():
        if len(path) == 1 and sub.get("type") == "object":
            assert sub["description"], path  # a section: a doc line, no default of its own
            continue
        assert "default" in sub and "description" in sub and "x-units" in sub, path
        assert sub["description"].strip(), path
        jsonschema.Draft202012Validator(sub).validate(sub["default"])  # the default obeys its own rule


def test_defaults_load_and_are_the_spec():
    recipe = load_recipe()
    assert recipe == Recipe()
    # json.dumps compares key order and int/float spelling too (0.0 vs 0)
    assert json.dumps(recipe_to_dict(recipe)) == json.dumps(SPEC_DEFAULTS)


def test_dataclass_defaults_come_from_the_schema():
    for name, sub in SCHEMA["properties"].items():
        field = Recipe.__dataclass_fields__[name]
        if sub["type"] == "array":
            item_cls = rc.LodLevel
            assert [f.name for f in dataclasses.fields(item_cls)] == list(sub["items"]["properties"])
            continue
        cls = type(field.default)
        assert [f.name for f in dataclasses.fields(cls)] == list(sub["properties"]), name
        for f in dataclasses.fields(cls):
            want = sub["properties"][f.name]["default"]
            got = recipe_to_dict(cls())[f.name]
            assert got == want and type(got) is type(want), (name, f.name, got, want)
    assert [f.name for f in dataclasses.fields(Recipe)] == list(SCHEMA["properties"])
    assert [f.name for f in dataclasses.fields(rc.DensityMask)] == list(
        SCHEMA["properties"]["density"]["properties"]["masks"]["items"]["properties"]
    )


@pytest.mark.parametrize("key", list(SPEC_ENUMS))
def test_enums_match_the_spec_and_the_type_hints(key):
    literal, spec = SPEC_ENUMS[key]
    assert SCHEMA["properties"][key[0]]["properties"][key[1]]["enum"] == spec
    assert list(typing.get_args(literal)) == spec


def test_recipe_is_frozen_and_hashable():
    recipe = load_recipe()
    with pytest.raises(dataclasses.FrozenInstanceError):
        recipe.children.count = 5  # type: ignore[misc]
    assert hash(recipe) == hash(Recipe())


# ----------------------------------------------------------------------------------------------------
# The example recipe


def test_example_recipe_loads_and_differs_from_defaults_only_where_it_says():
    recipe = load_recipe(EXAMPLE)
    got, default = recipe_to_dict(recipe), recipe_to_dict(Recipe())
    changed = {
        f"{section}.{key}"
        for section, values in got.items()
        if isinstance(values, dict)
        for key in values
        if values[key] != default[section][key]
    } | {
        section for section, values in got.items() if isinstance(values, list) and values != default[section]
    }
    assert changed == {"children.count", "deviations.stray_fraction", "lod"}
    assert recipe.children.count == 20000
    assert [level.fraction for level in recipe.lod] == [1.0, 0.4, 0.1]


def test_example_recipe_sets_every_key_with_a_comment():
    import tomllib

    text = EXAMPLE.read_text(encoding="utf-8")
    data = tomllib.loads(text)
    for section, sub in SCHEMA["properties"].items():
        tables = data[section] if sub["type"] == "array" else [data[section]]
        props = sub["items"]["properties"] if sub["type"] == "array" else sub["properties"]
        for table in tables:
            assert list(table) == list(props), section
        assert f"[{section}]" in text
    assert text.count("\n#") > 30


# ----------------------------------------------------------------------------------------------------
# Every kind of error names the file, the key and the rule

ERRORS = {
    # name: (recipe text, exact line in the message, rule)
    "unknown key": ("[children]\ncout = 5\n", "recipe.toml: [children]: unknown key 'cout'", "unknown-key"),
    "unknown key in a lod level": (
        "[[lod]]\nfractoin = 1.0\n",
        "recipe.toml: [[lod]][0]: unknown key 'fractoin' (did you mean 'fraction'?)",
        "unknown-key",
    ),
    "unknown section": (
        "[chidren]\ncount = 5\n",
        "recipe.toml: unknown section [chidren] (did you mean [children]?)",
        "unknown-key",
    ),
    "key outside a section": (
        "count = 5\n",
        "recipe.toml: unknown top-level key 'count': every key belongs to a [section] (did you mean "
        "[children].count?)",
        "unknown-key",
    ),
    "wrong type": (
        '[deviations]\namplitude = "big"\n',
        "recipe.toml: [deviations].amplitude: 'big' is not of type 'number'",
        "type",
    ),
    "float for an integer": (
        "[children]\ncount = 5000.0\n",
        "recipe.toml: [children].count: 5000.0 is not of type 'integer'",
        "type",
    ),
    "bool for a number": (
        "[widths]\nroot = true\n",
        "recipe.toml: [widths].root: True is not of type 'number'",
        "type",
    ),
    "section not a table": (
        "children = 5\n",
        "recipe.toml: [children]: 5 is not of type 'object'",
        "type",
    ),
    "above maximum": (
        "[deviations]\nstray_fraction = 1.5\n",
        "recipe.toml: [deviations].stray_fraction: 1.5 is greater than the maximum of 1",
        "maximum",
    ),
    "below minimum": (
        "[weights]\nneighbours = 2\n",
        "recipe.toml: [weights].neighbours: 2 is less than the minimum of 3",
        "minimum",
    ),
    "exclusive minimum": (
        "[widths]\nroot = 0.0\n",
        "recipe.toml: [widths].root: 0.0 is less than or equal to the minimum of 0",
        "exclusive-minimum",
    ),
    "not finite": (
        "[deviations]\namplitude = nan\n",
        "recipe.toml: [deviations].amplitude: nan is not a finite number",
        "finite",
    ),
    "infinite": (
        "[density]\nvalue = inf\n",
        "recipe.toml: [density].value: inf is not a finite number",
        "finite",
    ),
    "bad enum": (
        '[density]\nsource = "picture"\n',
        "recipe.toml: [density].source: 'picture' is not one of ['guides', 'uniform', 'image', 'primvar']",
        "enum",
    ),
    "ramp pair too long": (
        "[clumps]\nradius_profile = [[0.0, 1.0], [1.0, 0.5, 3.0]]\n",
        "recipe.toml: [clumps].radius_profile[1]: Expected at most 2 items but found 1 extra: 3.0",
        "items",
    ),
    "ramp too short": (
        "[clumps]\nradius_profile = [[0.0, 1.0]]\n",
        "recipe.toml: [clumps].radius_profile: [[0.0, 1.0]] has 1 entries but needs at least 2",
        "min-items",
    ),
    "ramp s out of range": (
        "[clumps]\nradius_profile = [[0.0, 1.0], [1.5, 0.5]]\n",
        "recipe.toml: [clumps].radius_profile[1][0]: 1.5 is greater than the maximum of 1",
        "maximum",
    ),
    "ramp not starting at 0": (
        "[clumps]\nradius_profile = [[0.1, 1.0], [1.0, 0.5]]\n",
        "recipe.toml: [clumps].radius_profile[0][0]: s = 0.1 but the profile must start at s = 0",
        "ramp-order",
    ),
    "ramp not increasing": (
        "[clumps]\nradius_profile = [[0.0, 1.0], [0.6, 0.5], [0.4, 0.4], [1.0, 0.2]]\n",
        "recipe.toml: [clumps].radius_profile[2][0]: s = 0.4 is not greater than the previous s = 0.6: "
        "s must increase",
        "ramp-order",
    ),
    "ramp not ending at 1": (
        "[clumps]\nradius_profile = [[0.0, 1.0], [0.9, 0.5]]\n",
        "recipe.toml: [clumps].radius_profile[1][0]: s = 0.9 but the profile must end at s = 1",
        "ramp-order",
    ),
    "lod first fraction": (
        "[[lod]]\nfraction = 0.5\n",
        "recipe.toml: [[lod]][0].fraction: is 0.5 but the first level must hold every child (fraction = 1)",
        "lod-order",
    ),
    "lod fraction increases": (
        "[[lod]]\n[[lod]]\nfraction = 0.5\ndistance = 10.0\n[[lod]]\nfraction = 0.6\ndistance = 20.0\n",
        "recipe.toml: [[lod]][2].fraction: 0.6 is greater than the previous level's 0.5: fractions must not "
        "increase",
        "lod-order",
    ),
    "lod distance not increasing": (
        "[[lod]]\n[[lod]]\nfraction = 0.5\ndistance = 10.0\n[[lod]]\nfraction = 0.2\ndistance = 10.0\n",
        "recipe.toml: [[lod]][2].distance: 10.0 is not greater than the previous level's 10.0: distances "
        "must increase",
        "lod-order",
    ),
    "lod empty": ("lod = []\n", "recipe.toml: [[lod]]: [] has 0 entries but needs at least 1", "min-items"),
    "image source without image": (
        '[density]\nsource = "image"\n',
        "recipe.toml: [density].image: is empty but source = 'image' reads the density from it",
        "source-needs-map",
    ),
    "mask naming nothing": (
        "[[density.masks]]\ninvert = true\n",
        "recipe.toml: [density].masks[0]: sets neither image nor primvar: a mask names exactly one",
        "one-map",
    ),
    "uniform density undefined": (
        '[density]\nsource = "uniform"\n[children]\ncount = 0\n',
        "recipe.toml: [density].value: 0 with [children].count = 0 leaves a uniform density undefined",
        "density-defined",
    ),
    "two combination maps": (
        '[interpolation]\ncombination_primvar = "c"\ncombination_image = "c.exr"\n',
        "recipe.toml: [interpolation].combination_image: is set and so is combination_primvar",
        "one-map",
    ),
    "preview resolution": (
        "[preview]\nresolution = [0, 540]\n",
        "recipe.toml: [preview].resolution[0]: 0 is less than the minimum of 1",
        "minimum",
    ),
    "missing image file": (
        '[density]\nsource = "image"\nimage = "maps/density.exr"\n',
        "recipe.toml: [density].image: 'maps/density.exr' (",
        "file-exists",
    ),
    "toml syntax": ("[children\ncount = 1\n", "recipe.toml: not valid TOML: ", "toml-syntax"),
}


@pytest.mark.parametrize("name", list(ERRORS))
def test_error_names_file_key_and_rule(tmp_path, monkeypatch, name):
    text, line, rule = ERRORS[name]
    error = load_error(tmp_path, monkeypatch, text)
    assert isinstance(error, InputError) and error.exit_code == EXIT_INVALID_INPUT == 3
    assert line in str(error), str(error)
    assert rule in [issue.rule for issue in error.issues], error.issues
    json.dumps([issue.to_json() for issue in error.issues])  # what `--json` prints


def test_every_error_is_reported_at_once(tmp_path, monkeypatch):
    text = (
        "count = 1\n[children]\ncout = 5\nseed = -1\n[deviations]\nstray_fraction = 1.5\npower = nan\n"
        "[clumps]\nradius_profile = [[0.2, 1.0], [1.0, 0.5]]\n[[lod]]\nfraction = 0.5\n"
    )
    error = load_error(tmp_path, monkeypatch, text)
    lines = str(error).splitlines()
    assert lines[0] == "recipe.toml: 7 errors in the recipe:"
    assert len(error.issues) == 7 and len(lines) == 8
    keys = [issue.key for issue in error.issues]
    # in section order, as the reference lists them; then keys outside any section
    assert keys == [
        "[children]",
        "[children].seed",
        "[clumps].radius_profile[0][0]",
        "[deviations].power",
        "[deviations].stray_fraction",
        "[[lod]][0].fraction",
        "",
    ]
    assert all(line.startswith("  recipe.toml: ") for line in lines[1:])


def test_unreadable_file(tmp_path):
    with pytest.raises(RecipeError, match=r"nothere\.toml: cannot read the recipe") as info:
        load_recipe(tmp_path / "nothere.toml")
    assert info.value.exit_code == 3


def test_not_utf8(tmp_path):
    path = tmp_path / "binary.toml"
    path.write_bytes(b"\xff\xfe[children]\n")
    with pytest.raises(RecipeError, match=r"binary\.toml: not valid TOML"):
        load_recipe(path)


# ----------------------------------------------------------------------------------------------------
# Overrides


def test_overrides_apply_before_validation(tmp_path):
    path = write(tmp_path, '[children]\ncount = 10\n[density]\nsource = "primvar"\n')
    recipe = load_recipe(path, {"children.count": 5000, "children.seed": 3, "density.primvar": "dens"})
    assert (recipe.children.count, recipe.children.seed, recipe.density.primvar) == (5000, 3, "dens")
    assert recipe.weights == Recipe().weights


def test_overrides_are_validated_and_named(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(RecipeError) as info:
        load_recipe(None, {"children.count": -5, "children.cout": 1, "deviations.amplitude": "big"})
    text = str(info.value)
    assert "<default recipe>: 3 errors in the recipe" in text
    assert "[children].count: -5 is less than the minimum of 0 (from override children.count)" in text
    assert "[children]: unknown key 'cout' (did you mean 'count'?) (from override children.cout)" in text
    assert (
        "[deviations].amplitude: 'big' is not of type 'number' (from override deviations.amplitude)" in text
    )
    assert info.value.exit_code == 2


def test_override_into_arrays_and_missing_sections():
    recipe = load_recipe(None, {"lod.0.points": 8, "clumps.radius_profile.1.1": 0.5})
    assert recipe.lod[0].points == 8
    assert recipe.clumps.radius_profile == ((0.0, 1.0), (1.0, 0.5))
    recipe = load_recipe(None, {"lod": [{}, {"fraction": 0.5, "distance": 10.0}]})
    assert [level.fraction for level in recipe.lod] == [1.0, 0.5]
    recipe = load_recipe(None, {"preview.resolution": (64, 32)})  # tuples are arrays
    assert recipe.preview.resolution == (64, 32)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"lod.1.points": 8}, "override 'lod.1.points': [[lod]] has 1 entry, so there is no [1]"),
        ({"children.count.x": 1}, "[children].count is 10000, not a table, so it has no key 'x'"),
        ({"0.count": 1}, "is not a dotted key"),
        ({"children..count": 1}, "is not a dotted key"),
    ],
)
def test_bad_override_keys(overrides, message):
    with pytest.raises(RecipeError, match=re.escape(message)) as info:
        load_recipe(None, overrides)
    assert info.value.exit_code == 2


@pytest.mark.parametrize(
    ("text", "key", "value"),
    [
        ("deviations.amplitude=0.05", "deviations.amplitude", 0.05),
        ("children.count = 5000", "children.count", 5000),
        ("output.float64=true", "output.float64", True),
        ('density.source="image"', "density.source", "image"),
        ("density.source=image", "density.source", "image"),  # a bare word is a string
        ("density.image=maps/d.exr", "density.image", "maps/d.exr"),
        ("density.image=", "density.image", ""),
        ("clumps.radius_profile=[[0, 1], [1, 0.5]]", "clumps.radius_profile", [[0, 1], [1, 0.5]]),
        ("lod.1.distance=20.0", "lod.1.distance", 20.0),
        ("lod=[{fraction = 1.0}, {fraction = 0.5, distance = 9.0}]", "lod", None),
    ],
)
def test_parse_set_option(text, key, value):
    got_key, got_value = parse_set_option(text)
    assert got_key == key
    if value is not None:
        assert got_value == value and type(got_value) is type(value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("deviations.amplitude", "--set 'deviations.amplitude': no '=': expected KEY=VALUE"),
        ("=0.05", "no key before '='"),
        ("deviations..amplitude=1", "'deviations..amplitude' is not a dotted key"),
        ("deviations amplitude=1", "is not a dotted key"),
        ("clumps.radius_profile=[[0, 1], [1, 0.5]", "is not a TOML value"),
        ('density.image="maps/d.exr', "is not a TOML value"),
    ],
)
def test_bad_set_syntax(text, message):
    with pytest.raises(RecipeError) as info:
        parse_set_option(text)
    assert message in str(info.value)
    assert info.value.exit_code == 2 and info.value.issues[0].rule == "set-syntax"


def test_set_value_that_parses_but_is_wrong_is_caught_by_the_schema():
    with pytest.raises(RecipeError, match=r"\[output\]\.float64: 'True' is not of type 'boolean'"):
        load_recipe(None, dict([parse_set_option("output.float64=True")]))


def test_cli_overrides():
    got = cli_overrides(children=5000, seed=3, set_options=["deviations.amplitude=0.05", "lod.0.points=8"])
    assert got == {
        "deviations.amplitude": 0.05,
        "lod.0.points": 8,
        "children.count": 5000,
        "children.seed": 3,
    }
    assert load_recipe(None, got).children.count == 5000
    assert cli_overrides(set_options=["children.seed=1", "children.seed=2"]) == {"children.seed": 2}
    with pytest.raises(UsageError, match=re.escape("--children 5 and --set children.count=6 both set")):
        cli_overrides(children=5, set_options=["children.count=6"])


# ----------------------------------------------------------------------------------------------------
# Round trip and recorded recipes


@pytest.mark.parametrize("source", ["defaults", "example"])
def test_round_trip(source):
    recipe = load_recipe() if source == "defaults" else load_recipe(EXAMPLE)
    data = recipe_to_dict(recipe)
    assert recipe_from_dict(data) == recipe
    assert recipe_from_dict(json.loads(json.dumps(data))) == recipe  # as recorded in a baked file
    assert recipe_to_dict(recipe_from_dict(data)) == data


def test_recipe_from_dict_validates_and_names_the_source():
    data = recipe_to_dict(Recipe())
    data["deviations"]["stray_fraction"] = 1.5
    data["children"]["cout"] = 1
    with pytest.raises(RecipeError) as info:
        recipe_from_dict(data, source="groom_bake.usdc:/Groom/bake.recipe")
    assert "groom_bake.usdc:/Groom/bake.recipe: [deviations].stray_fraction: 1.5 is greater" in str(
        info.value
    )
    assert len(info.value.issues) == 2
    with pytest.raises(RecipeError, match="is not of type 'object'"):
        recipe_from_dict([])  # type: ignore[arg-type]


def test_recipe_from_partial_dict_fills_defaults():
    recipe = recipe_from_dict({"children": {"count": 7}})
    assert recipe.children.count == 7 and recipe.deviations == Recipe().deviations


# ----------------------------------------------------------------------------------------------------
# Image paths


def test_relative_image_paths_resolve_against_the_recipe_folder(tmp_path, monkeypatch):
    folder = tmp_path / "shots" / "s010"
    for name in ("maps/density.exr", "maps/mask.exr", "maps/far.exr"):
        write(folder, "", name)
    path = write(
        folder,
        '[density]\nsource = "image"\nimage = "maps/density.exr"\n'
        '[[density.masks]]\nimage = "maps/../maps/mask.exr"\n'
        '[[lod]]\n[[lod]]\nfraction = 0.5\ndistance = 10.0\ndensity_image = "maps/far.exr"\n',
    )
    monkeypatch.chdir(tmp_path)  # not the recipe's folder
    recipe = load_recipe(os.path.relpath(path, tmp_path))
    assert recipe.density.image == str(folder / "maps" / "density.exr")
    assert recipe.density.masks[0].image == str(folder / "maps" / "mask.exr")
    assert recipe.lod[1].density_image == str(folder / "maps" / "far.exr")
    assert recipe.lod[0].density_image == "" and recipe.interpolation.combination_image == ""
    # recorded absolute: reloading elsewhere gives the same paths
    monkeypatch.chdir(folder)
    assert recipe_from_dict(recipe_to_dict(recipe)) == recipe


def test_override_paths_resolve_against_the_working_folder(tmp_path, monkeypatch):
    write(tmp_path / "work", "", "d.exr")
    recipe_path = write(tmp_path / "recipes", '[density]\nsource = "image"\n')
    monkeypatch.chdir(tmp_path / "work")
    recipe = load_recipe(recipe_path, dict([parse_set_option("density.image=d.exr")]))
    assert recipe.density.image == str(tmp_path / "work" / "d.exr")


def test_absolute_paths_are_kept_and_missing_files_allowed_when_asked(tmp_path):
    target = tmp_path / "elsewhere" / "c.exr"
    path = write(tmp_path, f"[interpolation]\ncombination_image = {json.dumps(str(target))}\n")
    with pytest.raises(RecipeError, match="is not a file"):
        load_recipe(path)
    assert load_recipe(path, check_files=False).interpolation.combination_image == str(target)
    relative = recipe_from_dict({"interpolation": {"combination_image": "c.exr"}}, base_dir=tmp_path)
    assert relative.interpolation.combination_image == str(tmp_path / "c.exr")


# ----------------------------------------------------------------------------------------------------
# Bounds from the issue, at and beyond each edge

BOUNDS = [
    # key, values that load, values that must not
    ("density.value", [0.0, 1e6], [-1e-9]),
    ("density.region_margin", [1e-6, 10.0], [0.0, -1.0]),
    ("density.map_resolution", [16, 8192], [15, 8193]),
    ("children.count", [0, 10**9], [-1]),
    ("children.seed", [0, 2**40], [-1]),
    ("weights.neighbours", [3, 64], [2, 65]),
    ("interpolation.combination", [0.0, 1.0], [-0.01, 1.01]),
    ("clumps.count", [0, 500], [-1]),
    ("deviations.amplitude", [0.0, 2.0], [-1e-9]),
    ("deviations.power", [1e-6, 8.0], [0.0]),
    ("deviations.modes", [1, 16], [0, 17]),
    ("deviations.stray_fraction", [0.0, 1.0], [-0.1, 1.5]),
    ("deviations.stray_amplitude", [1.0, 50.0], [0.99]),
    ("deviations.stray_width", [0.0, 1.0], [-0.1, 1.1]),
    ("widths.root", [1e-6, 1.0], [0.0]),
    ("widths.tip_ratio", [0.0, 1.0], [-0.1, 1.1]),
    ("widths.taper_power", [1e-6, 4.0], [0.0]),
    ("widths.random_scale", [0.0, 1.0], [-0.1, 1.1]),
    ("output.points_per_child", [2, 256], [1, 257]),
    ("output.chunk_children", [1000, 10**7], [999]),
    ("lod.0.fraction", [1.0], [0.0, 1.5]),
    ("lod.0.points", [2, 256], [1, 257]),
    ("lod.0.width_scale", [0.0, 3.0], [-1.0]),
    ("lod.0.distance", [0.0, 1e4], [-1.0]),
    ("preview.samples", [1, 8], [0, 9]),
]


@pytest.mark.parametrize(("key", "good", "bad"), BOUNDS, ids=[b[0] for b in BOUNDS])
def test_bounds_of_the_issue(key, good, bad):
    for value in good:
        load_recipe(None, {key: value})
    for value in bad:
        with pytest.raises(RecipeError, match=f"from override {key}"):
            load_recipe(None, {key: value})


# ----------------------------------------------------------------------------------------------------
# Hypothesis: any value within the schema's bounds loads, any value outside raises


def scalar_fields() -> dict[str, dict]:
    """Dotted key → schema of every scalar key of a section (density.source needs its map: left out)."""
    fields = {}
    for section, sub in SCHEMA["properties"].items():
        for key, leaf in sub.get("properties", {}).items():
            if leaf["type"] in ("number", "integer", "boolean") or "enum" in leaf:
                fields[f"{section}.{key}"] = leaf
    del fields["density.source"]
    return fields


SCALARS = scalar_fields()
BOUNDED = {k: s for k, s in SCALARS.items() if {"minimum", "exclusiveMinimum", "maximum"} & set(s)}


def valid_value(leaf: dict) -> st.SearchStrategy:
    if "enum" in leaf:
        return st.sampled_from(leaf["enum"])
    if leaf["type"] == "boolean":
        return st.booleans()
    low = leaf.get("minimum", leaf.get("exclusiveMinimum"))
    high = leaf.get("maximum", 10**12)
    if leaf["type"] == "integer":
        return st.integers(min_value=low, max_value=high)
    return st.floats(
        min_value=low,
        max_value=high,
        exclude_min="exclusiveMinimum" in leaf,
        allow_nan=False,
        allow_infinity=False,
    )


def invalid_value(leaf: dict) -> st.SearchStrategy:
    """Below the minimum, above the maximum, not finite, or of the wrong type."""
    options = [st.text(max_size=5), st.just([1]), st.just({"a": 1})]
    if leaf["type"] == "integer":
        options.append(st.floats(allow_nan=False).filter(lambda v: not float(v).is_integer()))
        options.append(st.booleans())
        if "minimum" in leaf:
            options.append(st.integers(max_value=leaf["minimum"] - 1))
        if "maximum" in leaf:
            options.append(st.integers(min_value=leaf["maximum"] + 1))
    else:
        options += [st.just(math.nan), st.just(math.inf), st.just(-math.inf), st.booleans()]
        if "minimum" in leaf:
            low = leaf["minimum"]
            options.append(st.floats(max_value=low, allow_nan=False).filter(lambda v, lo=low: v < lo))
        if "exclusiveMinimum" in leaf:
            low = leaf["exclusiveMinimum"]
            options.append(st.floats(max_value=low, allow_nan=False).filter(lambda v, lo=low: v <= lo))
        if "maximum" in leaf:
            high = leaf["maximum"]
            options.append(st.floats(min_value=high, allow_nan=False).filter(lambda v, hi=high: v > hi))
    return st.one_of(options)


@st.composite
def valid_overrides(draw) -> dict:
    keys = draw(st.lists(st.sampled_from(sorted(SCALARS)), min_size=1, max_size=6, unique=True))
    return {key: draw(valid_value(SCALARS[key])) for key in keys}


HYPOTHESIS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@HYPOTHESIS
@given(valid_overrides())
def test_any_valid_override_loads(overrides):
    data = recipe_to_dict(load_recipe(None, overrides))
    for key, value in overrides.items():
        section, name = key.split(".")
        assert data[section][name] == value


@HYPOTHESIS
@given(st.sampled_from(sorted(BOUNDED)).flatmap(lambda k: st.tuples(st.just(k), invalid_value(BOUNDED[k]))))
def test_any_out_of_bounds_override_raises(key_value):
    key, value = key_value
    with pytest.raises(RecipeError) as info:
        load_recipe(None, {key: value})
    section, name = key.split(".")
    assert f"<default recipe>: [{section}].{name}" in str(info.value)
    assert f"(from override {key})" in str(info.value)
    assert info.value.exit_code == 2


@st.composite
def ramps(draw) -> list:
    inner = draw(st.lists(st.floats(0.0, 1.0, exclude_min=True, exclude_max=True), max_size=6, unique=True))
    s = [0.0, *sorted(inner), 1.0]
    return [[x, draw(st.floats(0.0, 10.0))] for x in s]


@HYPOTHESIS
@given(ramps())
def test_any_increasing_ramp_loads_and_any_shuffle_raises(ramp):
    recipe = load_recipe(None, {"clumps.radius_profile": ramp})
    assert recipe.clumps.radius_profile == tuple(tuple(p) for p in ramp)
    with pytest.raises(RecipeError, match=r"ramp|s must"):
        load_recipe(None, {"clumps.radius_profile": ramp[::-1]})


@st.composite
def lod_levels(draw) -> list:
    n = draw(st.integers(1, 5))
    fractions = [
        1.0,
        *sorted(draw(st.lists(st.floats(1e-3, 1.0), min_size=n - 1, max_size=n - 1)), reverse=True),
    ]
    distances = sorted(draw(st.lists(st.floats(0.0, 1e5), min_size=n, max_size=n, unique=True)))
    return [{"fraction": f, "distance": d} for f, d in zip(fractions, distances)]


@HYPOTHESIS
@given(lod_levels())
def test_any_ordered_lod_loads_and_reversed_raises(levels):
    recipe = load_recipe(None, {"lod": levels})
    assert [level.distance for level in recipe.lod] == [level["distance"] for level in levels]
    if len(levels) > 1:
        with pytest.raises(RecipeError, match="lod"):
            load_recipe(None, {"lod": levels[::-1]})


# ----------------------------------------------------------------------------------------------------
# Generated reference


def test_docs_are_generated_from_the_schema(regen_golden):
    text = recipe_reference_markdown()
    if regen_golden:
        DOCS.write_text(text, encoding="utf-8")
    assert DOCS.read_text(encoding="utf-8") == text, (
        "docs/recipe.md is stale: regenerate with `python -m hairtool.recipe > docs/recipe.md` "
        "(or `python -m pytest --regen-golden`)"
    )
    for path, sub in schema_leaves():
        if len(path) == 1:
            assert f"\n## [{path[0]}]\n" in text or f"\n## [[{path[0]}]]\n" in text, path
        elif "default" in sub:
            assert f"| `{path[-1]}` |" in text, path


def test_lod_levels_without_points_take_points_per_child():
    """``--set output.points_per_child=32`` gives 32 points at full detail (it once gave the level
    default, 16); levels that set their own points keep them."""
    assert [lv.points for lv in load_recipe(None, {"output.points_per_child": 32}).lod] == [32]
    assert [lv.points for lv in load_recipe(None, {}).lod] == [16]
    overrides = {"output.points_per_child": 24, "lod.0.points": 12}
    assert [lv.points for lv in load_recipe(None, overrides).lod] == [12]
    example = load_recipe(REPO / "sample_assets" / "example_recipe.toml", {"output.points_per_child": 24})
    assert [lv.points for lv in example.lod] == [16, 8, 4]  # set in the file
