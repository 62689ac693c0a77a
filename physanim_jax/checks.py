"""Range checks for config fields and command-line values, and the limits they share.

Every config dataclass checks its numbers here, in `__post_init__`, so a bad value is one
`ValueError` line naming it (`ppo.learning_rate must be in (0, 1], got nan`) before anything is
built or compiled. Pure Python: the command line checks its flags with it before importing JAX.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping
from typing import Any, NamedTuple

MAX_SECONDS = 3600.0
"""The longest span anything simulates or scripts (play, render, evaluation horizons, joystick
times): an hour is 108,000 control steps at 30 Hz, already hours of compute and a trajectory
buffer of gigabytes; beyond it a typo (1e9, inf) would only run out of memory."""

MAX_STARTS = 4096
"""Most start frames per clip of an evaluation: each is one environment of the batch."""

MAX_NUM_ENVS = 2**20
"""Most environments in parallel: each holds a whole physics state (tens of KB for a humanoid)
plus its rollout, so a million already needs tens of GB; more fits no device."""

MAX_BATCH = 2**26
"""Most transitions per PPO iteration (num_envs x unroll_length): each stores its observation
(about 1 KB), so this bound is already 64 GB of rollout."""

MAX_PIXELS = 4096
"""Largest render panel side in pixels (OpenGL's offscreen buffers stop at 8-16k on most drivers,
and a frame of 4096 x 4096 is already 48 MB)."""


class Range(NamedTuple):
    """The numbers a value may take: finite, in [low, high] (low excluded when `open_low`), an
    integer when `integer`; `unit` is named in the message."""

    low: float = -math.inf
    high: float = math.inf
    open_low: bool = False
    integer: bool = False
    unit: str = ""

    def text(self) -> str:
        """The range as the message states it: ">= 1", "> 0", "in (0, 3600] seconds"."""
        if self.low > -math.inf and self.high < math.inf:
            text = f"in {'(' if self.open_low else '['}{self.low:g}, {self.high:g}]"
        elif self.low > -math.inf:
            text = f"{'>' if self.open_low else '>='} {self.low:g}"
        elif self.high < math.inf:
            text = f"<= {self.high:g}"
        else:
            text = "a finite number"
        if self.integer:
            text = "an integer" if text == "a finite number" else f"an integer {text}"
        return f"{text} {self.unit}".rstrip()

    def contains(self, value: Any) -> bool:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if self.integer and not isinstance(value, int):
            return False
        if not math.isfinite(value):
            return False
        return (value > self.low if self.open_low else value >= self.low) and value <= self.high

    def check(self, name: str, value: Any) -> None:
        """Raise `ValueError("NAME must be RANGE, got VALUE")` unless `value` is in the range."""
        if not self.contains(value):
            raise ValueError(f"{name} must be {self.text()}, got {value!r}")


COUNT = Range(1, integer=True)
"""An integer >= 1 (iterations, environments, checkpoints kept...)."""
COUNT_OR_ZERO = Range(0, integer=True)
POSITIVE = Range(0, open_low=True)
NON_NEGATIVE = Range(0)
FRACTION = Range(0, 1)
FINITE = Range()
SECONDS = Range(0, MAX_SECONDS, open_low=True, unit="seconds")


def check_fields(config: Any, section: str, ranges: Mapping[str, Range]) -> None:
    """Check fields of the dataclass `config` against their `ranges`, each named
    `SECTION.FIELD` in the message; a tuple field has every item checked, a None one is skipped."""
    for name, allowed in ranges.items():
        value = getattr(config, name)
        for item in value if isinstance(value, (tuple, list)) else () if value is None else (value,):
            if not allowed.contains(item):
                shown = list(value) if isinstance(value, (tuple, list)) else value
                raise ValueError(f"{section}.{name} must be {allowed.text()}, got {shown!r}")


def did_you_mean(word: str, choices: Iterable[str], prefix: str = "", suffix: str = "") -> str:
    """"; did you mean PREFIX+CHOICE+SUFFIX?" for the closest of `choices` (`difflib`), or ""
    when none is close."""
    close = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f"; did you mean {prefix}{close[0]}{suffix}?" if close else ""
