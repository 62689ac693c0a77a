"""physanim-jax: physics-based character animation controllers from a rigged, animated character."""

import os
import sys

__version__ = "0.1.0"

# XLA:CPU in jaxlib 0.10.2 can deadlock (all threads idle, the result never ready) running
# MJX's batched while-loops under its concurrency-optimised scheduler: seen on 2 cores with
# a vmapped mjx.step at 64+ envs, every time. The sequential scheduler avoids it. This must
# be set before JAX creates its CPU backend; a user's own setting of the flag wins.
_XLA_WORKAROUND = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
if "xla_cpu_enable_concurrency_optimized_scheduler" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {_XLA_WORKAROUND}".strip()

# MuJoCo picks its OpenGL platform once, when `mujoco` is first imported; on a Linux machine
# with no display the default (GLFW) cannot open a context, so offscreen rendering (`render`,
# the checkpoint renders in TensorBoard) defaults to EGL there. A user's own MUJOCO_GL wins.
if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and sys.platform.startswith("linux"):
    os.environ["MUJOCO_GL"] = "egl"
