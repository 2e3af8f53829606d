import random

import pytest

from agent.run.loss import MessageLoss


def test_draws_match_a_seeded_generator_and_none_are_made_at_zero():
    model = MessageLoss(0.3, seed=7)
    rng = random.Random(7)
    assert [model.lost() for _ in range(1000)] == [rng.random() < 0.3 for _ in range(1000)]
    quiet = MessageLoss(0.0, seed=7)
    assert not quiet and not any(quiet.lost() for _ in range(100))
    quiet.probability = 0.5  # nothing was drawn at 0: the draws start at the seed's first value
    fresh = random.Random(7)
    assert [quiet.lost() for _ in range(50)] == [fresh.random() < 0.5 for _ in range(50)]


def test_reseed_and_range():
    a, b = MessageLoss(0.5, seed=1), MessageLoss(0.5, seed=2)
    b.reseed(1)
    assert [a.lost() for _ in range(200)] == [b.lost() for _ in range(200)]
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError):
            MessageLoss(bad)
