"""The one message-loss model: each delivery (or each send) is lost independently with probability p.

Used by an agent's fault injection (its outgoing state messages), by the in-memory bus (each delivery)
and by the lock-step in-memory runner (each delivery): the same draws from the same seeded generator,
so a seeded run loses the same messages every time.
"""

from __future__ import annotations

import random


class MessageLoss:
    """Independent losses with probability `probability`, drawn from random.Random(seed)."""

    __slots__ = ("_rng", "probability")

    def __init__(self, probability: float = 0.0, seed: int = 0) -> None:
        if not 0.0 <= probability <= 1.0:
            raise ValueError(f"a loss probability is within 0..1, got {probability!r}")
        self.probability = probability
        self._rng = random.Random(seed)

    def __bool__(self) -> bool:
        """Does this model lose anything at all?"""
        return self.probability > 0.0

    def lost(self) -> bool:
        """Is the next message lost? (No draw is made while the probability is 0.)"""
        return self.probability > 0.0 and self._rng.random() < self.probability

    def reseed(self, seed: int) -> None:
        self._rng = random.Random(seed)
