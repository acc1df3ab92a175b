"""``ajcli export``: the designed controller as data (JSON, MAT) and as C99 code.

:func:`build_export` extracts the model of the export from a vehicle; one
writer per format turns it into files, and the readers turn the data files
back into it (:func:`rebuild_controller` then steps it in Python).
"""

from .model import FORMAT, GEAR_FIELDS, ControllerExport, GearExport, ScenarioTable, build_export, rebuild_controller

__all__ = ["FORMAT", "GEAR_FIELDS", "ControllerExport", "GearExport", "ScenarioTable", "build_export",
           "rebuild_controller"]
