"""Shared fixtures: the bundled vehicles and a helper that edits a vehicle file's text."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from ajcli.vehicle import load_vehicle, parse_vehicle

ROOT = Path(__file__).resolve().parents[1]
SEDAN = ROOT / "vehicles" / "p2-sedan-8at.toml"
SUV = ROOT / "vehicles" / "p2-suv-7at-lash.toml"


@pytest.fixture(scope="session")
def sedan_text() -> str:
    return SEDAN.read_text()


@pytest.fixture(scope="session")
def sedan():
    return load_vehicle(SEDAN)


@pytest.fixture(scope="session")
def suv():
    return load_vehicle(SUV)


def edited(text: str, old: str, new: str) -> str:
    """``text`` with the single occurrence of ``old`` replaced; fails loudly if absent."""
    assert text.count(old) == 1, f"{old!r} occurs {text.count(old)} times"
    return text.replace(old, new)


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
