"""The learning-rate schedules `PPOConfig.lr_schedule` names, each described once: the config
check, the optimizer and the SGD step read this table."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import optax


class LrSchedule(NamedTuple):
    """step_size(learning_rate, num_updates): Adam's step size, a number or an optax schedule
    over the run's SGD updates; adapts: the SGD step moves it toward `PPOConfig.desired_kl`
    (`ppo.adapt_learning_rate`)."""

    step_size: Callable[[float, int], optax.ScalarOrSchedule]
    adapts: bool = False


LR_SCHEDULES = {
    "linear": LrSchedule(lambda lr, n: optax.linear_schedule(lr, 0.0, n)),
    "constant": LrSchedule(lambda lr, n: lr),
    "adaptive": LrSchedule(lambda lr, n: lr, adapts=True),
}
"""Every schedule `PPOConfig.lr_schedule` may name."""
