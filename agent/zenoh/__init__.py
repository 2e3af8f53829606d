"""The Zenoh bindings: the session hub, the state bus, the transports of a robot alone and of a packed
process, the world service's sensors binding, and every Zenoh configuration."""
