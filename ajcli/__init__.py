"""ajcli: anti-jerk control design for parallel hybrid (P2) drivelines with dead time.

The method is Pham, Seifried, Scholz, "Anti-Jerk Control of a Parallel Hybrid
Electrified Vehicle with Dead Time", IFAC PapersOnLine 50-1 (2017).
"""

from importlib.metadata import PackageNotFoundError, version

from .vehicle import Vehicle, default_vehicle_path, load_vehicle

try:
    __version__ = version("ajcli")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["Vehicle", "load_vehicle", "default_vehicle_path", "__version__"]
