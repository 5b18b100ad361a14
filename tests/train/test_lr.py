"""The shared learning-rate schedule: warm-up, constant peak, optional cosine decay to a floor."""

import math

import pytest

from dmap.train.diffusion import TrainConfig
from dmap.train.lr import learning_rate


def test_warmup_then_constant_without_decay():
    rates = [learning_rate(s, 1e-3, warmup_steps=10, steps=100) for s in range(100)]
    assert rates[0] == pytest.approx(1e-4)
    assert rates[9] == pytest.approx(1e-3)
    assert all(r == pytest.approx(1e-3) for r in rates[9:])


def test_cosine_decay_reaches_the_floor_and_is_monotone():
    kw = dict(warmup_steps=10, steps=200, decay_from=120, floor=0.1)
    rates = [learning_rate(s, 1e-3, **kw) for s in range(201)]
    assert rates[119] == pytest.approx(1e-3)
    assert rates[160] == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 0.5))))
    assert rates[200] == pytest.approx(1e-4)
    assert all(a >= b for a, b in zip(rates[120:], rates[121:]))


def test_decay_from_inside_the_warmup_never_exceeds_it():
    assert learning_rate(2, 1e-3, warmup_steps=10, steps=20, decay_from=0) == pytest.approx(3e-4)


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="floor"):
        learning_rate(0, 1e-3, warmup_steps=1, steps=10, decay_from=0, floor=1.5)
    with pytest.raises(ValueError, match="lr_floor"):
        TrainConfig(lr_floor=-0.1)
    with pytest.raises(ValueError, match="decay_from"):
        TrainConfig(decay_from=-3)
