"""Launching a swarm on this host: the child-process supervisor, the router, the local swarm
launcher, `swarmpath run`/`demo`, and the in-memory runners."""
