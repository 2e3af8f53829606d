"""The in-memory runners: lock-step rounds of a model's batch core over a bus (lockstep.py, with
run_memory, which asks the mission's model for its runner: one module a model), and the asyncio runner
of real agents over the in-memory bus (asyncmem.py)."""
