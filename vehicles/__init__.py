"""Bundled vehicle files (installed as the data package ajcli.vehicles)."""
