# PPO: PPOConfig's defaults (physanim_jax/train/config.py, every field documented there).
