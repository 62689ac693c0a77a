# A full run: ExperimentConfig's defaults (physanim_jax/train/config.py, every field documented there).
