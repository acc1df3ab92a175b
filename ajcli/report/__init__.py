"""Reports: view model (numbers -> strings), plots (matplotlib -> SVG), HTML and PDF.

The report reads result objects and never recomputes control numbers.
"""
