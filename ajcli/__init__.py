"""ajcli: anti-jerk control design for parallel hybrid (P2) drivelines with dead time.

The method is Pham, Seifried, Scholz, "Anti-Jerk Control of a Parallel Hybrid
Electrified Vehicle with Dead Time", IFAC PapersOnLine 50-1 (2017).

>>> import ajcli
>>> vehicle = ajcli.load_vehicle(ajcli.default_vehicle_path())
>>> result = ajcli.design(vehicle, gears=[1])           # doctest: +SKIP
>>> rows = ajcli.sweep(vehicle, measurement_dead_times=[0.0, 0.02]).rows  # doctest: +SKIP
"""

import os

# The matrices here are small (15 x 15): BLAS threads cost more than they give, and the work
# is spread over processes instead (jobs=). Only takes effect if numpy is not imported yet.
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

from .vehicle import Vehicle, default_vehicle_path, load_vehicle  # noqa: E402

#: Imported on first use, so that the command line starts without the numerical stack.
_LAZY = {"design": ".pipeline", "sweep": ".sweeps"}


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version  # 50 ms: only when asked for
    try:
        return version("ajcli")
    except PackageNotFoundError:  # running from a source tree that is not installed
        return "0+unknown"


def __getattr__(name: str):
    if name == "__version__":
        globals()[name] = value = _version()
        return value
    if name in _LAZY:
        from importlib import import_module
        value = getattr(import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Vehicle", "load_vehicle", "default_vehicle_path", "design", "sweep", "__version__"]
