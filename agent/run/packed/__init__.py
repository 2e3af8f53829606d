"""A packed process: the loop every model shares (loop.py), one adapter per model (paper.py, swept.py)
and the reports (reports.py)."""
