"""``python -m ajcli``: the command line."""

from .cli import main

main()
