# The procedural ragdoll's rules: RagdollConfig's defaults (physanim_jax/ragdoll/config.py,
# every field documented there). A preset file lists only the fields it changes.
