"""The learning-rate schedule every dmap training loop shares.

A linear warm-up over ``warmup_steps``, then the peak rate, then (when asked) a cosine decay from
step ``decay_from`` to the last step, down to ``floor`` times the peak. The rate depends only on the
step, so a resumed run continues the same curve, and a constant-rate run can be annealed later by
resuming it with ``decay_from`` set to its current step (and ``steps`` to where the decay ends).
"""

from __future__ import annotations

import math
from typing import Optional


def learning_rate(step: int, peak: float, *, warmup_steps: int, steps: int,
                  decay_from: Optional[int] = None, floor: float = 0.05) -> float:
    """The rate of optimiser step ``step`` (0-based).

    Args:
        step: the step about to be taken.
        peak: the rate after warm-up.
        warmup_steps: steps of the linear warm-up (0 or 1: none).
        steps: the run's last step (the decay reaches ``floor * peak`` there).
        decay_from: first step of the cosine decay; ``None`` keeps the peak to the end.
        floor: the final rate as a fraction of ``peak``.
    """
    if not 0.0 <= floor <= 1.0:
        raise ValueError(f"learning rate floor {floor} must lie in [0, 1]")
    warm = peak * min(1.0, (step + 1) / max(warmup_steps, 1))
    if decay_from is None or step < decay_from:
        return warm
    t = min(1.0, (step - decay_from) / max(1, steps - decay_from))
    return min(warm, peak * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * t))))
