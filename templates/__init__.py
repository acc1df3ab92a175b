"""Report templates (installed as the data package ajcli.templates); jinja2 files, not code."""

__all__: list[str] = []   # a data package: templates and CSS, no Python names
