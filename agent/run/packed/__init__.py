"""A packed process: the loop every model shares (loop.py), one adapter per model (its `packed` part:
paper.py for the models over robots) and the reports (reports.py)."""
