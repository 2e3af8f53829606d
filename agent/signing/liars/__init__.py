"""The lying signers of the adversary, one per cost model that has its own signer (agent/run/liar.py)."""
