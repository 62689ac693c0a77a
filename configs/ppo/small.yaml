# Small networks and batch for quick runs and tests (CPU minutes).
# Environments stepped in parallel (the batch axis, sharded over devices).
num_envs: 64
# Control steps each environment runs per iteration (rollout length T).
unroll_length: 16
# Minibatches per epoch, drawn by shuffling the iteration's num_envs x unroll_length transitions;
# that batch size must be divisible by it.
num_minibatches: 4
# Passes over each iteration's batch.
num_epochs: 3
# Adam's initial step size.
learning_rate: 0.0003
# "linear": decays to 0 over the run's updates (ML-Agents' default); "constant".
lr_schedule: linear
# Discount.
gamma: 0.99
# GAE's lambda.
gae_lambda: 0.95
# PPO's ratio clip.
clip_epsilon: 0.2
# Weight of the entropy bonus, on the entropy per action dimension (ML-Agents' beta).
entropy_cost: 0.009
# Weight of the value loss.
value_cost: 0.5
# Global gradient-norm clip.
max_grad_norm: 0.5
# Hidden layer sizes of the policy MLP.
policy_hidden: [128, 128]
# Hidden layer sizes of the value MLP.
value_hidden: [128, 128]
# Hidden activation: "elu", "tanh", "relu" or "swish" (ONNX export maps each one).
activation: elu
# Initial log standard deviation of the Gaussian policy (state-independent, learned).
init_log_std: -0.5
# Running mean/std normalisation of observations (part of the policy, so export carries it).
normalize_observations: true
# Normalised observations are clipped to +-this (ML-Agents' convention).
observation_clip: 5.0
# Standardise advantages per minibatch.
normalize_advantages: true
# Rewards are multiplied by this before GAE.
reward_scaling: 1.0
