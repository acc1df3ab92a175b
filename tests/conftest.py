"""Shared fixtures: the bundled vehicles and builders of edited vehicles (from tests/references.py)."""

from __future__ import annotations

import dataclasses
import pytest

from ajcli.vehicle import load_vehicle, parse_vehicle
from references import SEDAN, SUV, edited


@pytest.fixture(scope="session")
def sedan_text() -> str:
    return SEDAN.read_text()


@pytest.fixture(scope="session")
def sedan():
    return load_vehicle(SEDAN)


@pytest.fixture(scope="session")
def suv():
    return load_vehicle(SUV)


@pytest.fixture
def vehicle_from(sedan_text):
    """Parse the sedan with replacements ``[(old, new), ...]`` applied."""
    def build(*replacements: tuple[str, str]):
        text = sedan_text
        for old, new in replacements:
            text = edited(text, old, new)
        return parse_vehicle(text, "edited.toml")
    return build


@pytest.fixture(scope="session")
def with_couplings():
    """``vehicle`` with coupling fields replaced: ``with_couplings(v, drive_shaft={"backlash": 0.03})``."""
    def build(vehicle, **changes):
        unknown = set(changes) - {c.name for c in vehicle.couplings}
        assert not unknown, f"no coupling {unknown}"
        return dataclasses.replace(vehicle, couplings=tuple(
            dataclasses.replace(c, **changes.get(c.name, {})) for c in vehicle.couplings))
    return build
