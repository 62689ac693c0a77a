"""Episode starts weighted by where the policy fails (`EnvConfig.failure_starts`, BeyondMimic's
adaptive sampling).

Each clip's start frames (those `playback_reset` draws from) are split into bins of
`bin_seconds`. The training state holds `StartStats`: per (clip, bin), exponentially smoothed
counts of the control steps spent there and of the failures there, updated once per PPO
iteration from its rollout (`update`). A bin's failure rate is failures / steps; a reset draws
its bin from `weights(stats)`, (1 - uniform_share) x the rates (each also lifting the bin
before it by `lookback`), normalised, + uniform_share x the uniform start (clip uniform, frame
uniform in the clip, as `playback_reset`), then its frame uniformly inside the bin (`draw`).
With no failure counted yet the weights are the uniform start's.

Host setup once (`StartSampler(library, config)`); everything else is pure JAX. Bins are
flattened: clip c's bin k is index c * K + k, K the most bins of any clip; a shorter clip's
extra bins have zero weight.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from physanim_jax.env.config import FailureStartConfig
from physanim_jax.kinematic.clips import ClipLibrary, PlaybackState


class StartStats(struct.PyTreeNode):
    """The sampler's statistics, [C * K] each (flattened bins): smoothed control steps spent in
    each bin per iteration (visits) and failures there (failures)."""

    visits: jax.Array
    failures: jax.Array


class StartSampler:
    """The failure-weighted start distribution over a clip library's start frames."""

    def __init__(self, library: ClipLibrary, config: FailureStartConfig):
        self.config = config
        num_frames = np.asarray(library.num_frames)
        starts = num_frames - 1  # frames 0 .. num_frames - 2 may start an episode (`playback_reset`)
        cyclic = np.asarray(library.cyclic)
        self.bin_frames = max(int(round(config.bin_seconds / library.dt)), 1)
        """Control frames per bin."""
        self.num_bins = np.asarray([math.ceil(s / self.bin_frames) for s in starts], np.int32)
        """[C] bins of each clip."""
        C, K = len(starts), int(self.num_bins.max())
        self.shape = (C, K)
        size = np.zeros((C, K))
        successor = np.full((C, K), -1, np.int32)
        for c, (s, n) in enumerate(zip(starts, self.num_bins)):
            for k in range(n):
                size[c, k] = min(self.bin_frames, s - k * self.bin_frames)
                if k + 1 < n:
                    successor[c, k] = c * K + k + 1
                elif cyclic[c] and n > 1:
                    successor[c, k] = c * K  # a loop's last bin leads into its first
        self.uniform = jnp.asarray((size / size.sum(1, keepdims=True) / C).ravel(), jnp.float32)
        """[C * K] the uniform start's bin probabilities (clip uniform, then frame uniform)."""
        self.valid = jnp.asarray((size > 0).ravel())
        self.successor = jnp.asarray(successor.ravel())
        self.bin_size = jnp.asarray(size.ravel(), jnp.int32)
        self.last_bin = jnp.asarray(self.num_bins - 1, jnp.int32)

    @property
    def size(self) -> int:
        """Flattened bins, C * K."""
        return self.shape[0] * self.shape[1]

    def init(self) -> StartStats:
        zeros = jnp.zeros(self.size, jnp.float32)
        return StartStats(visits=zeros, failures=zeros)

    def locate(self, playback: PlaybackState) -> jax.Array:
        """The flattened bin of a clip frame (frames past the last start frame: the last bin)."""
        k = jnp.minimum(playback.frame // self.bin_frames, self.last_bin[playback.clip])
        return (playback.clip * self.shape[1] + k).astype(jnp.int32)

    def failure_rates(self, stats: StartStats) -> jax.Array:
        """[C * K] failures per control step spent in each bin (0 where none was spent)."""
        return jnp.where(stats.visits > 0, stats.failures / jnp.maximum(stats.visits, 1e-6), 0.0)

    def weights(self, stats: StartStats) -> jax.Array:
        """[C * K] the start distribution (sums to 1; zero on padding bins)."""
        rate = self.failure_rates(stats)
        ahead = jnp.where(self.successor >= 0, rate[jnp.maximum(self.successor, 0)], 0.0)
        score = jnp.where(self.valid, rate + self.config.lookback * ahead, 0.0)
        total = jnp.sum(score)
        failed = jnp.where(total > 0, score / jnp.maximum(total, 1e-12), self.uniform)
        u = self.config.uniform_share
        return (1.0 - u) * failed + u * self.uniform

    def draw(self, weights: jax.Array, key: jax.Array) -> PlaybackState:
        """A start drawn from `weights`: a bin, then a frame uniformly inside it."""
        k_bin, k_frame = jax.random.split(key)
        logits = jnp.where(weights > 0, jnp.log(jnp.maximum(weights, 1e-30)), -jnp.inf)
        flat = jax.random.categorical(k_bin, logits)
        clip, k = flat // self.shape[1], flat % self.shape[1]
        frame = k * self.bin_frames + jax.random.randint(k_frame, (), 0, jnp.maximum(self.bin_size[flat], 1))
        return PlaybackState(clip=clip.astype(jnp.int32), frame=frame.astype(jnp.int32), offset=jnp.zeros(3, jnp.float32))

    def update(self, stats: StartStats, bins: jax.Array, failed: jax.Array) -> StartStats:
        """The statistics after an iteration whose steps started in `bins` (any shape, flattened
        bin indices) and ended in a failure where `failed` (same shape, 0 or 1)."""
        bins = jnp.reshape(bins, -1)
        visits = jnp.zeros(self.size, jnp.float32).at[bins].add(1.0)
        failures = jnp.zeros(self.size, jnp.float32).at[bins].add(jnp.reshape(failed, -1).astype(jnp.float32))
        a = self.config.smoothing
        return StartStats(visits=(1.0 - a) * stats.visits + a * visits, failures=(1.0 - a) * stats.failures + a * failures)
