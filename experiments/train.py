"""Train a controller: the Hydra application (`physanim train` runs the same one).

    python experiments/train.py                                  # bundled CMU walk, defaults
    python experiments/train.py experiment=smoke                 # a two-minute run
    python experiments/train.py rig.path=my_character.bvh env.physics=mjx
    python experiments/train.py -m ppo.learning_rate=1e-4,3e-4 experiment.seed=0,1   # a sweep

Each run writes into runs/<experiment.name>/<overrides>/ (so the same command resumes);
`physanim plot RUN` draws its curves. Configs: configs/ (mirrors physanim_jax/train/config.py).
"""

import sys

import physanim_jax  # noqa: F401  (sets the XLA:CPU workaround flag before JAX starts)
from physanim_jax.app import main

if __name__ == "__main__":
    sys.exit(main())
