"""Training over 1 and 2 local processes, side by side in one run: env-steps/s, the
cross-process collective's share of an iteration, efficiency per core, and the communication
volume per iteration (what N hosts would exchange).

  python benchmarks/scaling.py [--envs 128] [--unroll 16] [--iterations 8] [--physics mujoco]

Each layout trains the bundled CMU walk from the same seed with the same batch, as `physanim
train` does (`experiment.distributed=true` and JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES /
JAX_PROCESS_ID for two processes), with the C engine's threads split so the layouts use the
same cores: one process with every core's threads, or two processes with half each (one
device each). The rate is the median of `perf/env_steps_per_s` over the iterations after the
first two (compilation). The collective's share is estimated in the two-process layout: a
gradient-sized exchange between the processes over gloo (`process_allgather`, which for two
processes moves what an all-reduce moves), timed alone, times the number of reductions an
iteration makes (one per SGD step plus the normaliser's), over the iteration's time.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, os, sys, time
import jax, numpy as np
from physanim_jax.train.config import from_dict, TrainConfig
from physanim_jax.train.loop import train
config = from_dict(TrainConfig, json.loads(sys.argv[1]))
result = train(config, sys.argv[2])
out = {"process": jax.process_index(), "params": int(sum(np.size(x) for x in jax.tree.leaves(result.state.params)))}
if jax.process_count() > 1:  # a gradient-sized exchange alone, timed
    from jax.experimental import multihost_utils
    grad = np.zeros(out["params"], np.float32)
    multihost_utils.process_allgather(grad)
    t = time.perf_counter()
    for _ in range(20):
        multihost_utils.process_allgather(grad)
    out["allreduce_s"] = (time.perf_counter() - t) / 20
print(json.dumps(out))
"""


def _config(args, threads: int, distributed: bool) -> dict:
    sys.path.insert(0, str(ROOT))
    from physanim_jax.train.config import TrainConfig, to_dict

    data = to_dict(TrainConfig())
    data["rig"]["mirror"] = False
    data["env"] |= {"physics": args.physics, "physics_threads": threads}
    data["ppo"] |= {"num_envs": args.envs, "unroll_length": args.unroll}
    data["experiment"] |= {
        "total_env_steps": args.iterations * args.envs * args.unroll,
        "checkpoint_every": 10**6,
        "progress": False,
        "tensorboard": False,
        "plot": False,
        "eval_starts": 0,
        "distributed": distributed,
    }
    return data


def _layout(args, processes: int) -> dict:
    cores = os.cpu_count() or 1
    threads = max(cores // processes, 1)
    run = Path(tempfile.mkdtemp()) / "run"
    port = socket.socket()
    port.bind(("127.0.0.1", 0))
    address = f"127.0.0.1:{port.getsockname()[1]}"
    port.close()
    procs = []
    for i in range(processes):
        env = dict(os.environ, JAX_PLATFORMS="cpu")
        if processes > 1:
            env |= {"JAX_COORDINATOR_ADDRESS": address, "JAX_NUM_PROCESSES": str(processes), "JAX_PROCESS_ID": str(i)}
        config = json.dumps(_config(args, threads, processes > 1))
        out = open(run.parent / f"{i}.out", "w")  # noqa: SIM115  (closed below, after the process ends)
        procs.append((subprocess.Popen([sys.executable, "-c", WORKER, config, str(run)], env=env, stdout=out, stderr=subprocess.DEVNULL), out))
    results = []
    for p, out in procs:
        p.wait()
        out.close()
        if p.returncode:
            raise SystemExit(f"a {processes}-process run failed (status {p.returncode})")
        results.append(json.loads(Path(out.name).read_text().strip().splitlines()[-1]))
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    rates = sorted(r["perf/env_steps_per_s"] for r in rows[2:])
    seconds = sorted(r["perf/iteration_s"] for r in rows[2:])
    return {"processes": processes, "threads_each": threads, "rate": rates[len(rates) // 2], "iteration_s": seconds[len(seconds) // 2]} | results[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=128)
    parser.add_argument("--unroll", type=int, default=16)
    parser.add_argument("--iterations", type=int, default=8)
    parser.add_argument("--physics", default="mujoco")
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from physanim_jax.train.config import PPOConfig

    ppo = PPOConfig()
    one, two = _layout(args, 1), _layout(args, 2)
    cores = os.cpu_count() or 1
    reductions = ppo.num_epochs * ppo.num_minibatches + 1
    volume = two["params"] * 4 * reductions
    share = two["allreduce_s"] * reductions / two["iteration_s"]
    print(f"{args.physics}, {args.envs} envs x {args.unroll} steps per iteration, {cores} cores, {two['params']:,} parameters")
    print(f"{'layout':<22} {'env-steps/s':>12} {'per core':>10} {'iteration s':>12}")
    for r in (one, two):
        print(f"{r['processes']} process(es) x {r['threads_each']} thr {r['rate']:>12,.0f} {r['rate'] / cores:>10,.0f} {r['iteration_s']:>12.3f}")
    print(f"2 processes / 1: {two['rate'] / one['rate']:.2f}x on the same {cores} cores")
    print(f"gradient-sized exchange over gloo: {1e3 * two['allreduce_s']:.2f} ms x {reductions} per iteration = {100 * share:.1f}% of an iteration")
    print(f"communication per iteration and process: {volume / 1e6:.1f} MB ({reductions} reductions of {two['params'] * 4 / 1e6:.2f} MB)")


if __name__ == "__main__":
    main()
