"""Report templates (installed as the data package ajcli.templates); jinja2 files, not code."""
