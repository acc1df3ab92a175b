"""Hostile vehicle files: plausibility bounds, size limits, capped problem lists (issue 10)."""

import pytest

from ajcli import bounds
from ajcli.bounds import BOUNDS, bound_for, bounds_table
from ajcli.errors import MAX_PROBLEMS_SHOWN, VehicleFileError
from ajcli.vehicle import load_vehicle, parse_vehicle

from references import ROOT, SEDAN, SUV, edited


def refused(text: str) -> list[tuple[str, str]]:
    with pytest.raises(VehicleFileError) as info:
        parse_vehicle(text, "hostile.toml")
    return info.value.problems


# the fuzz campaign's finite but absurd values: each refused with its key path
@pytest.mark.parametrize("old, new, key", [
    ("ice = 0.20", "ice = 1e-308", "inertias.ice"),
    ("damping = 38.0", "damping = 1e308", "couplings.drive_shaft.damping"),
    ("final_drive_ratio = 3.15", "final_drive_ratio = 1e-308", "vehicle.final_drive_ratio"),
    ("measurement_dead_time = 0.010", "measurement_dead_time = 1e308", "ecu.measurement_dead_time"),
    ("sample_time = 0.001", "sample_time = 1e-308", "ecu.sample_time"),
    ("sample_time = 0.001", "sample_time = 1e-5", "ecu.sample_time"),
    ("wheel_radius = 0.32", "wheel_radius = 1e308", "vehicle.wheel_radius"),
    ("mass = 1950.0", "mass = 1e308", "vehicle.mass"),
    ("ice_torque = [0.0, 150.0]", "ice_torque = [0.0, 1e308]", "scenario[0].ice_torque[1]"),
    ("stiffness = 5600.0", "stiffness = 1e300", "couplings.drive_shaft.stiffness"),
    ("gear_ratios = [5.000, 3.200", "gear_ratios = [5.000, 1e-300", "vehicle.gear_ratios[1]"),
    ("feedback_gain = 30.0", "feedback_gain = 1e200", "controller.feedback_gain"),
    ("observer_bandwidth = 60.0", "observer_bandwidth = 1e6", "controller.observer_bandwidth"),
    ("ice_torque_rate_limit = 2000.0", "ice_torque_rate_limit = 1e-300", "controller.ice_torque_rate_limit"),
    ("drag_area = 0.58", "drag_area = 1e9", "road.drag_area"),
])
def test_absurd_values_are_refused_with_the_key(sedan_text, old, new, key):
    found = refused(edited(sedan_text, old, new))
    assert [k for k, _ in found] == [key]
    assert "implausible" in found[0][1] and "between" in found[0][1]


def test_absurd_nonlinear_values(sedan_text):
    text = edited(SUV.read_text(), "backlash = 0.03", "backlash = 7.0")
    assert [k for k, _ in refused(text)] == ["couplings.drive_shaft.backlash"]
    text = edited(SUV.read_text(), "torque = [-1368.0,", "torque = [-1e300,")
    assert [k for k, _ in refused(text)] == ["couplings.torsional_damper.torque[0]"]


def test_the_bundled_vehicles_lie_well_inside_the_bounds():
    for path in sorted((ROOT / "vehicles").glob("*.toml")):
        load_vehicle(path)


@pytest.mark.parametrize("path, pattern", [
    ("inertias.ice", "inertias.*"), ("couplings.gearbox.damping", "couplings.*.damping"),
    ("scenario[3].ice_torque[1]", "scenario[].ice_torque"), ("vehicle.gear_ratios[7]", "vehicle.gear_ratios"),
])
def test_bound_lookup(path, pattern):
    assert bound_for(path) is BOUNDS[pattern]


def test_no_bound_for_a_nested_key_of_another_depth():
    assert bound_for("inertias.ice.extra") is None
    assert bound_for("format") is None


def test_every_bound_is_a_real_range_with_a_reason():
    for pattern, b in BOUNDS.items():
        assert b.low < b.high and b.why, pattern


def test_documented_in_vehicle_format():
    text = (ROOT / "docs" / "vehicle-format.md").read_text()
    assert bounds_table() in text


# ----------------------------------------------------------------- limits that join keys
def test_dead_time_in_samples_is_bounded(sedan_text):
    text = edited(sedan_text, "measurement_dead_time = 0.010", "measurement_dead_time = 0.45")
    (key, what), = refused(text)
    assert key == "ecu" and "458 samples" in what and f"at most {bounds.MAX_DELAY_SAMPLES}" in what


def test_simulated_samples_are_bounded(sedan_text):
    text = edited(edited(sedan_text, "sample_time = 0.001", "sample_time = 0.0001"),
                  "duration = 2.0\n\n", "duration = 500.0\n\n")
    found = refused(text)
    assert [k for k, _ in found] == ["scenario[0].duration"] and "5e+06 samples" in found[0][1]


def test_observer_faster_than_nyquist_is_refused(sedan_text):
    found = refused(edited(sedan_text, "observer_bandwidth = 60.0", "observer_bandwidth = 3000.0"))
    assert found[0][0] == "controller.observer_bandwidth" and "Nyquist" in found[0][1]


def test_transition_must_end_before_the_run(sedan_text):
    found = refused(edited(sedan_text, "start = 0.1\nduration = 2.0\n\n", "start = 1.99\nduration = 2.0\n\n"))
    assert [k for k, _ in found] == ["scenario[0].start"] and "before the run" in found[0][1]


# ----------------------------------------------------------------- crashes of check
def test_scenario_without_ice_torque(sedan_text):
    found = refused(edited(sedan_text, "ice_torque = [0.0, 150.0]\n", ""))
    assert found == [("scenario[0].ice_torque", "missing (required)")]


@pytest.mark.parametrize("nested", ["[" * 500 + "]" * 500, "{a = " * 500 + "1" + "}" * 500])
def test_deep_nesting_is_refused(sedan_text, nested):
    found = refused(sedan_text.replace("format = 1\n", f"format = 1\nx = {nested}\n"))
    assert found == [("", "not a vehicle file: arrays or tables nested too deeply")]


def test_an_integer_with_310_digits(sedan_text):
    found = refused(edited(sedan_text, "mass = 1950.0", "mass = " + "9" * 310))
    assert found == [("vehicle.mass", "must be a number of plausible size, got an integer of 310 digits")]


def test_an_integer_beyond_pythons_digit_limit(sedan_text):
    found = refused(edited(sedan_text, "mass = 1950.0", "mass = " + "9" * 5000))
    assert found[0][0] == "" and "not valid TOML" in found[0][1]


@pytest.mark.parametrize("name", ["tip\u0007in", "a\u001bb", "\u0085", "x" * 201])
def test_names_that_tables_plots_and_xml_cannot_hold(sedan_text, name):
    escaped = "".join(c if c.isprintable() else f"\\u{ord(c):04x}" for c in name)
    found = refused(edited(sedan_text, 'name = "tip-in"', f'name = "{escaped}"'))
    assert [k for k, _ in found] == ["scenario[0].name"]


def test_names_with_tabs_and_newlines_are_fine(vehicle_from):
    assert vehicle_from(('name = "tip-in"', 'name = "tip\\tin\\n2"')).scenarios[0].name == "tip\tin\n2"


def test_a_long_string_is_not_echoed_whole(sedan_text):
    found = refused(edited(sedan_text, "mass = 1950.0", 'mass = "' + "x" * 100_000 + '"'))
    assert len(found[0][1]) < 120


# ----------------------------------------------------------------- size and count limits
def test_check_dev_zero_is_refused_without_reading_it_all():
    with pytest.raises(VehicleFileError, match="larger than 1024 KiB"):
        load_vehicle("/dev/zero")


def test_a_file_over_the_size_limit(tmp_path):
    big = tmp_path / "big.toml"
    big.write_text(SEDAN.read_text() + "# " + "x" * bounds.MAX_FILE_BYTES + "\n")
    with pytest.raises(VehicleFileError, match="larger than"):
        load_vehicle(big)


def test_the_problem_list_is_capped(sedan_text):
    extra = "".join(f"k{i} = 1\n" for i in range(5000))
    with pytest.raises(VehicleFileError) as info:
        parse_vehicle(edited(sedan_text, "[inertias]\n", "[inertias]\n" + extra), "many.toml")
    message = str(info.value)
    assert message.startswith("many.toml: 5000 problems")
    assert message.count("\n") == MAX_PROBLEMS_SHOWN + 1
    assert message.endswith(f"... and {5000 - MAX_PROBLEMS_SHOWN} more")
    assert len(info.value.problems) == 5000


def test_a_directory_is_a_readable_error(tmp_path):
    with pytest.raises(VehicleFileError, match="cannot read the file"):
        load_vehicle(tmp_path)
