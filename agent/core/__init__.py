"""The sans-IO planner core: pure functions and state machines, no asyncio, zenoh, clock or sockets."""
