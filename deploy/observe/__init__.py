"""Observing a running swarm: the monitor, the observer of a swarm that keeps running, the sensor
recorder, and fault injection."""
