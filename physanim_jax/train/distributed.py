"""One run over several processes (`experiment.distributed=true`): `jax.distributed` joins them
into one global mesh, each process owning its local devices and their share of the
environments, so N machines step N times the environments (the C engine's physics included:
`wrappers.Batched` with a mesh runs each shard's callback in the process that holds it).

Started the same way under any launcher: the same `physanim train ...` in every process, with
either JAX_COORDINATOR_ADDRESS (host:port of process 0), JAX_NUM_PROCESSES and JAX_PROCESS_ID in
the environment, or none of them and a cluster JAX detects (SLURM, Open MPI, Kubernetes).
CPU processes talk over gloo (JAX's CPU collectives), GPUs over NCCL.
"""

from __future__ import annotations

import os

import jax
import numpy as np

from physanim_jax.errors import PhysanimError

ENV_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
"""The variables that start a process of a run on any launcher: all three, or none."""


class DistributedError(PhysanimError):
    """The processes of a distributed run could not be started or joined (one line)."""

    def __init__(self, problem: str):
        super().__init__("experiment.distributed", problem)


def initialize() -> None:
    """Join this process to the run (once; a second call does nothing): from `ENV_VARS` when set,
    else from the cluster JAX detects. Raises `DistributedError` naming what is missing."""
    if jax.distributed.is_initialized():
        return
    given = {k: os.environ.get(k) for k in ENV_VARS}
    missing = [k for k, v in given.items() if not v]
    if missing and len(missing) < len(ENV_VARS):
        raise DistributedError(f"{', '.join(missing)} unset; set all of {', '.join(ENV_VARS)} or none (a cluster launcher's own)")
    kwargs = {}
    if not missing:
        try:
            kwargs = {"coordinator_address": given["JAX_COORDINATOR_ADDRESS"], "num_processes": int(given["JAX_NUM_PROCESSES"]), "process_id": int(given["JAX_PROCESS_ID"])}
        except ValueError:
            raise DistributedError(f"JAX_NUM_PROCESSES and JAX_PROCESS_ID must be integers, got {given['JAX_NUM_PROCESSES']!r}, {given['JAX_PROCESS_ID']!r}") from None
    try:
        jax.distributed.initialize(**kwargs)
    except (ValueError, RuntimeError) as e:
        how = "from " + ", ".join(ENV_VARS) if kwargs else "with no cluster detected and none of " + ", ".join(ENV_VARS) + " set"
        raise DistributedError(f"cannot join the run {how}: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None


MEET_TIMEOUT_SECONDS = 1800
"""How long a process waits at `meet` for the others (they may compile or load data at
different speeds; JAX's CPU collectives give up on a peer after 30 s)."""


def meet(name: str) -> None:
    """Wait until every process of the run reaches this point (`name`, the same in each), for
    up to `MEET_TIMEOUT_SECONDS`. One process: returns at once."""
    if jax.process_count() == 1:
        return
    from jax._src import distributed as jax_distributed  # the client's barrier has no public alias

    jax_distributed.global_state.client.wait_at_barrier(f"physanim:{name}", MEET_TIMEOUT_SECONDS * 1000)


def agree(*values: int) -> tuple[int, ...]:
    """Each value's largest in any process (every process calls it with as many values): what
    ends a run (a signal one process caught, process 0's clock running out) must end it in all
    of them, or the others wait forever in the next collective. One process: the values."""
    if jax.process_count() == 1:
        return tuple(int(v) for v in values)
    from jax.experimental import multihost_utils

    gathered = multihost_utils.process_allgather(np.asarray(values, np.int32))
    return tuple(int(x) for x in np.asarray(gathered).reshape(-1, len(values)).max(0))


def on_host(tree):
    """`tree`'s replicated arrays as NumPy (what one process alone may compute with: a global
    array inside a jit makes it a collective the other processes never join)."""
    return jax.tree.map(lambda x: np.asarray(x.addressable_data(0)) if isinstance(x, jax.Array) else x, tree)
