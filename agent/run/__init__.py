"""Agent processes: the process itself, a robot alone (Agent), the packed robots of a process, the
liar, and what they run on in tests (memnet, replay, loss)."""
