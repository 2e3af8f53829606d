"""The swept model's own measurements (the experiments that compare the models are one level up)."""
