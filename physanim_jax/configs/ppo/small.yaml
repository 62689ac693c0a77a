# Small networks and batch for quick runs and tests (CPU minutes); the rest as PPOConfig's defaults.
num_envs: 64
unroll_length: 16
num_minibatches: 4
policy_hidden: [128, 128]
value_hidden: [128, 128]
