# PPO as the paper's ML-Agents set it (its learning rate, 1e-4, is also the default's initial one).
lr_schedule: linear
gamma: 0.99
entropy_cost: 0.009
policy_hidden: [512, 512]
value_hidden: [512, 512]
init_log_std: 0.0
