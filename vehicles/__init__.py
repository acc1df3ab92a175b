"""Bundled vehicle files (installed as the data package ajcli.vehicles)."""

__all__: list[str] = []   # a data package: TOML files, no Python names
