import dataclasses
import math

import pytest

from ajcli.errors import VehicleFileError
from ajcli.vehicle import COUPLING_NAMES, DEFAULT_SCENARIOS, default_vehicle_path, load_vehicle, parse_vehicle

from references import SUV, edited


def problems(vehicle_from, *replacements):
    with pytest.raises(VehicleFileError) as info:
        vehicle_from(*replacements)
    return info.value.problems, str(info.value)


def test_reference_vehicle_reads(sedan):
    assert sedan.name.startswith("Reference P2 PHEV sedan")
    assert sedan.gear_ratios == (5.0, 3.2, 2.143, 1.72, 1.313, 1.0, 0.823, 0.64)
    assert [c.name for c in sedan.couplings] == list(COUPLING_NAMES)
    assert sedan.vehicle_inertia == pytest.approx(1950.0 * 0.32 ** 2 + 4.0)
    assert sedan.total_ratio(1) == pytest.approx(5.0 * 3.15)
    assert sedan.ecu.total_dead_time == pytest.approx(0.010 + 0.008 + 0.0005)
    assert [s.name for s in sedan.scenarios] == ["tip-in", "tip-out"]
    assert sedan.is_linear


def test_nonlinear_vehicle_reads(suv):
    damper = suv.coupling("torsional_damper")
    assert damper.characteristic.twist == (-0.30, -0.12, 0.0, 0.12, 0.30)
    assert damper.hysteresis == 8.0
    assert suv.coupling("drive_shaft").backlash == 0.03
    assert not suv.is_linear
    assert suv.warnings() == []


def test_defaults_of_optional_keys(vehicle_from):
    v = vehicle_from(("observer_bandwidth = 60.0\n", ""), ("em_torque_limit = 250.0\n", ""),
                     ("wheel_inertia = 4.0\n", ""))
    assert v.controller.observer_bandwidth == 60.0
    assert v.controller.em_torque_limit is None
    assert v.wheel_inertia == 0.0


def test_default_scenario_when_none_given(sedan_text):
    text = sedan_text[: sedan_text.index("[[scenario]]")]
    assert parse_vehicle(text).scenarios == DEFAULT_SCENARIOS


def test_bundled_vehicle_is_the_reference():
    path = default_vehicle_path()
    assert path.is_file()
    assert load_vehicle(path).name.startswith("Reference P2 PHEV sedan")


@pytest.mark.parametrize("old, new, key, words", [
    ("mass = 1950.0", "", "vehicle.mass", "missing"),
    ("mass = 1950.0", "mass = 1950.0\nmas = 3.0", "vehicle.mas", "did you mean 'mass'"),
    ("[couplings.drive_shaft]", "[couplings.driveshaft]", "couplings.driveshaft", "did you mean 'drive_shaft'"),
    ("mass = 1950.0", 'mass = "heavy"', "vehicle.mass", "must be a number"),
    ("mass = 1950.0", "mass = true", "vehicle.mass", "must be a number"),
    ("mass = 1950.0", "mass = nan", "vehicle.mass", "finite"),
    ("wheel_radius = 0.32", "wheel_radius = inf", "vehicle.wheel_radius", "finite"),
    ("mass = 1950.0", "mass = 0.0", "vehicle.mass", "positive"),
    ("ice = 0.20", "ice = -0.2", "inertias.ice", "positive"),
    ("stiffness = 5600.0", "stiffness = 0", "couplings.drive_shaft.stiffness", "positive"),
    ("damping = 38.0", "damping = -1.0", "couplings.drive_shaft.damping", "negative"),
    ("measurement_dead_time = 0.010", "measurement_dead_time = -0.001", "ecu.measurement_dead_time", "negative"),
    ("sample_time = 0.001", "sample_time = 0.0", "ecu.sample_time", "positive"),
    ("feedback_gain = 30.0", "feedback_gain = -30.0", "controller.feedback_gain", "positive"),
    ("gear_ratios = [5.000, 3.200, 2.143, 1.720, 1.313, 1.000, 0.823, 0.640]", "gear_ratios = []",
     "vehicle.gear_ratios", "at least 1"),
    ("gear_ratios = [5.000, 3.200, 2.143, 1.720, 1.313, 1.000, 0.823, 0.640]",
     "gear_ratios = [5.0, -3.2]", "vehicle.gear_ratios[1]", "positive"),
    ("gear_ratios = [5.000, 3.200, 2.143, 1.720, 1.313, 1.000, 0.823, 0.640]", "gear_ratios = 5.0",
     "vehicle.gear_ratios", "must be a list"),
    ("ice_torque = [0.0, 150.0]", "ice_torque = [0.0, 150.0, 3.0]", "scenario[0].ice_torque", "exactly 2"),
    ("ice_torque = [0.0, 150.0]", "ice_torque = [10.0, 10.0]", "scenario[0].ice_torque", "differ"),
    ('name = "tip-out"', 'name = "tip-in"', "scenario[1].name", "duplicate"),
    ("format = 1", "format = 2", "format", "unsupported format 2"),
    ("format = 1", "", "format", "missing"),
    ("format = 1", "format = 1.0", "format", "whole number"),
    ("[road]", "[roads]", "roads", "did you mean 'road'"),
    ("grade = 0.0", "grade = 2.0", "road.grade", "between"),
    ('name = "Reference P2 PHEV sedan, 8-speed automatic"', 'name = ""', "vehicle.name", "empty"),
])
def test_each_problem_names_its_key(vehicle_from, old, new, key, words):
    found, message = problems(vehicle_from, (old, new))
    assert any(k == key and words in what for k, what in found), found
    assert f"edited.toml: {key}: " in message


def test_missing_table(sedan_text):
    start = sedan_text.index("[ecu]")
    end = sedan_text.index("[controller]")
    with pytest.raises(VehicleFileError) as info:
        parse_vehicle(sedan_text[:start] + sedan_text[end:], "x.toml")
    assert ("ecu", "missing (required table)") in info.value.problems


def test_every_problem_reported_at_once(vehicle_from):
    found, message = problems(vehicle_from, ("mass = 1950.0", "mass = -1"),
                              ("ice = 0.20", "ice = nan"), ("em = 0.09", "emm = 0.09"))
    keys = {k for k, _ in found}
    assert {"vehicle.mass", "inertias.ice", "inertias.emm", "inertias.em"} <= keys
    assert message.startswith("edited.toml: 4 problems")


def test_malformed_toml_names_the_file_and_line(vehicle_from):
    found, message = problems(vehicle_from, ("mass = 1950.0", "mass = = 1950.0"))
    assert message.startswith("edited.toml: not valid TOML")
    assert "line" in message


def test_a_byte_order_mark_is_read_past_and_kept_in_the_text(tmp_path, sedan, sedan_text):
    """Windows editors save UTF-8 with a BOM, which tomllib refuses ('Invalid statement' at line 1, column 1)."""
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + sedan_text.encode("utf-8"))
    read = load_vehicle(path)
    assert dataclasses.replace(read, source=sedan.source) == sedan
    assert read.source_text.encode("utf-8") == path.read_bytes()     # the export's SHA-256 is the file's


def test_unreadable_file(tmp_path):
    with pytest.raises(VehicleFileError) as info:
        load_vehicle(tmp_path / "nope.toml")
    assert "nope.toml: cannot read the file" in str(info.value)


@pytest.mark.parametrize("old, new, key, words", [
    ("twist = [-0.30, -0.12, 0.0, 0.12, 0.30]", "twist = [-0.30, 0.12, 0.0, 0.12, 0.30]", "twist",
     "strictly increasing"),
    ("torque = [-1368.0, -288.0, 0.0, 288.0, 1368.0]", "torque = [-1368.0, -288.0, 0.0, 288.0]",
     "torque", "as many values as twist"),
    ("torque = [-1368.0, -288.0, 0.0, 288.0, 1368.0]", "torque = [-1368.0, -288.0, 5.0, 288.0, 1368.0]",
     "twist", "pass through (0, 0)"),
    ("torque = [-1368.0, -288.0, 0.0, 288.0, 1368.0]", "torque = [-1368.0, 288.0, 0.0, 288.0, 1368.0]",
     "torque", "strictly increasing"),
    ("torque = [-1368.0, -288.0, 0.0, 288.0, 1368.0]\n", "", "torque", "needs both"),
    ("hysteresis = 8.0", "hysteresis = -8.0", "hysteresis", "negative"),
    ("twist = [-0.30, -0.12, 0.0, 0.12, 0.30]", "twist = [-0.30, -0.12, nan, 0.12, 0.30]", "twist[2]",
     "finite"),
])
def test_damper_characteristic_problems(old, new, key, words):
    text = edited(SUV.read_text(), old, new)
    with pytest.raises(VehicleFileError) as info:
        parse_vehicle(text, "suv.toml")
    full = f"couplings.torsional_damper.{key}"
    assert any(k == full and words in what for k, what in info.value.problems), info.value.problems


def test_lash_table_and_friction_on_any_coupling(vehicle_from):
    v = vehicle_from(("stiffness = 2600.0", "stiffness = 2600.0\nbacklash = 0.01"),
                     ("stiffness = 70000.0", "stiffness = 70000.0\nhysteresis = 3.0\n"
                      "twist = [-0.01, 0.0, 0.02]\ntorque = [-700.0, 0.0, 1400.0]"))
    assert v.coupling("torsional_damper").backlash == 0.01
    prop = v.coupling("propeller_shaft")
    assert prop.hysteresis == 3.0 and prop.characteristic.torque == (-700.0, 0.0, 1400.0)
    assert v.coupling("drive_shaft").backlash == 0.0


def test_backlash_problems_name_their_coupling(vehicle_from):
    found, _ = problems(vehicle_from, ("stiffness = 2600.0", "stiffness = 2600.0\nbacklash = -0.01"))
    assert found[0][0] == "couplings.torsional_damper.backlash"
    assert "negative" in found[0][1]


def test_slope_mismatch_is_a_warning_not_an_error():
    text = edited(SUV.read_text(), "stiffness = 2400.0", "stiffness = 3000.0")
    v = parse_vehicle(text)
    assert len(v.warnings()) == 2 and "slope" in v.warnings()[0]


def test_with_ecu_returns_a_copy(sedan):
    other = sedan.with_ecu(measurement_dead_time=0.02)
    assert other.ecu.measurement_dead_time == 0.02
    assert sedan.ecu.measurement_dead_time == 0.010
    assert math.isclose(other.ecu.dead_time, 0.028)


def test_a_value_where_a_table_belongs(vehicle_from):
    found, message = problems(vehicle_from, ("format = 1", "format = 1\ncontroller = 5"),
                              ("[controller]", "[controller_settings]"))
    assert ("controller", "must be a table, got 5") in found
    assert any(k == "controller_settings" and "did you mean 'controller'" in w for k, w in found)


def test_scenarios_must_be_an_array_of_tables(sedan_text):
    text = sedan_text[: sedan_text.index("[[scenario]]")].replace("format = 1", "format = 1\nscenario = 3")
    with pytest.raises(VehicleFileError, match=r"scenario: must be an array of tables"):
        parse_vehicle(text)
