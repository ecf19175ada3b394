"""Shared fixtures: real assets (skipped where ../shared/assets is absent), CLI runner, golden files."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from click.testing import CliRunner

REPO = Path(__file__).resolve().parent.parent
FIXTURES = Path(__file__).resolve().parent / "fixtures"
ASSETS = Path(os.environ.get("HAIRTOOL_ASSETS", REPO.parent / "shared" / "assets"))
SAMPLE = REPO / "sample_assets" / "sample_groom.usda"


def sample_module():
    """``sample_assets/make_sample_groom.py`` as a module (its builders and ``main``)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "make_sample_groom", REPO / "sample_assets" / "make_sample_groom.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


#: Each real asset: file, and the prims that select its guides and scalp for commands that
#: need one groom (validate checks every prim without them).
ASSET_GROOMS = {
    "tressfx_ratboy_mohawk": (
        "tressfx_ratboy_mohawk/tressfx_ratboy_mohawk.usdc",
        ["/Groom/mohawk"],
        ["/Groom/body"],
    ),
    "tressfx_ponytail": ("tressfx_ponytail/tressfx_ponytail.usdc", ["/Groom/hair"], ["/Groom/head"]),
    "tressfx_bear": ("tressfx_bear/tressfx_bear.usdc", ["/Groom/fur"], ["/Groom/body"]),
    "tressfx_testhair1": ("tressfx_testhair1/tressfx_testhair1.usdc", ["/Groom/hair"], ["/Groom/sphere"]),
    "sintel_lite": ("sintel_lite/sintel_lite.usdc", ["/Groom/guides"], ["/Groom/body"]),
}


def pytest_addoption(parser):
    parser.addoption(
        "--regen-golden",
        action="store_true",
        help="Rewrite the files under tests/golden/ from the current code instead of comparing.",
    )


@pytest.fixture
def regen_golden(request) -> bool:
    return bool(request.config.getoption("--regen-golden"))


def asset_path(name: str) -> Path:
    """Path of a real asset, or skip the test where the assets folder is absent."""
    path = ASSETS / ASSET_GROOMS[name][0]
    if not path.exists():
        pytest.skip(f"real asset {name} not found under {ASSETS}")
    return path


@pytest.fixture
def cli():
    """Invoke the CLI in-process: cli("validate", path, "--json") -> click Result."""
    from hairtool.cli import main

    runner = CliRunner()

    def invoke(*args: str):
        return runner.invoke(main, [str(a) for a in args], catch_exceptions=False)

    return invoke


@pytest.fixture
def sample_groom() -> Path:
    if not SAMPLE.exists():
        pytest.fail(f"{SAMPLE} is missing: run python sample_assets/make_sample_groom.py")
    return SAMPLE


def usd_validation_errors(path) -> list[str]:
    """usd-core's own validators (UsdValidation, what usdchecker runs) on a file: error messages."""
    from pxr import Usd, UsdValidation

    import hairtool.usd  # noqa: F401  (registers hairtool's schemas before the registry is built)

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    errors = UsdValidation.ValidationContext(validators).Validate(Usd.Stage.Open(str(path)))
    return [f"{e.GetType()}: {e.GetMessage()}" for e in errors]


# Hypothesis profiles: "ci" (default, what .ci/run runs: derandomized, so a run is the same every time;
# a clean CI checkout has no example database) and "long" (HYPOTHESIS_PROFILE=long: random, 400 examples).
from hypothesis import HealthCheck, settings  # noqa: E402

_SUPPRESS = [HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
settings.register_profile(
    "ci", max_examples=20, deadline=None, suppress_health_check=_SUPPRESS, derandomize=True
)
settings.register_profile("long", max_examples=400, deadline=None, suppress_health_check=_SUPPRESS)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
