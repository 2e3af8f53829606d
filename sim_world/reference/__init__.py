"""What ground truth says of a plan, per cost model: truth.py is the seam (the Truth a model gives the
result writer, the verifier and the runners), and one module a model (its `truth` part) beside it."""
