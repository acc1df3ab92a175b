"""ajcli: anti-jerk control design for parallel hybrid (P2) drivelines with dead time.

The method is Pham, Seifried, Scholz, "Anti-Jerk Control of a Parallel Hybrid
Electrified Vehicle with Dead Time", IFAC PapersOnLine 50-1 (2017); docs/method.md
gives the equations as implemented.

The modules by layer, each using only those above it:

- *Input*: ``errors`` (the exceptions), ``validation`` (typed reading of TOML tables),
  ``vehicle`` (vehicle files into frozen dataclasses), ``specs`` (value lists of the CLI).
- *Numerics*: ``discretize`` (ZOH with fractional dead times), ``freqresp`` (frequency
  responses), ``margins`` (delay, phase and gain margins of any SISO loop).
- *Driveline*: ``driveline`` (the eight-inertia chain of a gear), ``modal`` (its modes),
  ``reduction`` (the three-mass model), ``structure`` (the three together for one gear).
- *Control*: ``ploop`` (P feedback with dead time), ``feedforward`` (flatness-based ICE
  transition), ``feedback`` (dead-time compensated feedback), ``strategies`` (the registry
  of strategies).
- *Simulation*: ``plant`` (the nonlinear plant), ``simulation`` (closed-loop load changes),
  ``metrics`` (the quality of a load change), ``comfort`` (ISO 2631-1 weighting),
  ``rating`` (ratings against thresholds, the recommendation per gear).
- *Pipelines*: ``executor`` (batches over processes or Dask), ``pipeline`` (``design``:
  vehicle to per-gear results), ``sweeps`` (``sweep``: dead times and gains).
- *Output*: ``jsonout`` (results.json), ``output`` (atomic files), ``tables`` and
  ``sweep_table`` (terminal text), ``report`` (HTML and PDF), ``export`` (the controller as
  C99, JSON and MAT), ``cli`` (the command line).

The names below are importable from the package itself; each is imported when first used.

>>> import ajcli
>>> vehicle = ajcli.load_vehicle(ajcli.default_vehicle_path())
>>> vehicle.gears
(1, 2, 3, 4, 5, 6, 7, 8)
>>> m = ajcli.delay_margin(__import__("control").tf([2.0], [1.0, 1.0]))  # L = 2 / (s + 1)
>>> round(m.crossovers[0].phase_margin_deg, 3), round(m.delay_margin, 4)    # 180 - atan(sqrt 3)
(120.0, 1.2092)
>>> ajcli.DesignResult.__module__, ajcli.SweepResult.__module__
('ajcli.pipeline', 'ajcli.sweeps')
"""

from __future__ import annotations

#: Public name -> the module that defines it. Imported on first use, so that the command line
#: starts without the numerical stack (``ajcli --help`` and ``ajcli check`` import no numpy).
_EXPORTS = {
    "Vehicle": "vehicle", "load_vehicle": "vehicle", "parse_vehicle": "vehicle",
    "default_vehicle_path": "vehicle",
    "design": "pipeline", "DesignResult": "pipeline", "GearDesign": "pipeline", "GearControl": "pipeline",
    "sweep": "sweeps", "SweepResult": "sweeps", "SweepRow": "sweeps",
    "LoadChangeMetrics": "metrics", "Trace": "simulation",
    "delay_margin": "margins", "DelayMargin": "margins", "Crossover": "margins",
    "AjcliError": "errors", "VehicleFileError": "errors", "DesignError": "errors",
    "ReportError": "report.render",
}

__all__ = ["__version__", *_EXPORTS]


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version  # 50 ms: only when asked for
    try:
        return version("ajcli")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "0+unknown"


def __getattr__(name: str):
    if name == "__version__":
        value = _version()
    elif name in _EXPORTS:
        from importlib import import_module
        value = getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
