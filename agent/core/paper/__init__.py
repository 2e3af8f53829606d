"""The paper's cost model: the tree over robots, S/SM/U, theta_d and Table 1 (model.py registers it)."""
