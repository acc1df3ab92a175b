"""Reports: view model (numbers -> strings), plots (matplotlib -> SVG), HTML and PDF.

The report reads result objects and never recomputes control numbers.
"""

__all__: list[str] = []      # the modules are the interface: build, view, plots, render
