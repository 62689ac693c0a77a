# The DReCon tracking task: EnvConfig's defaults, the default recipe (physanim_jax/env/config.py,
# every field documented there; the README's "The default recipe" says why each was chosen).
