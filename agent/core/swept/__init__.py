"""The swept transport model: the tree over (robot, object heading), moves checked against the scans
(model.py registers it)."""
