# The bundled CMU 131_01 walk (path null). Another character: rig.path=FILE [rig.motions=[CLIP,...]].
# Every key of a group file overrides its dataclass's default (physanim_jax/train/config.py:
# RigSource); a file holds only what its preset changes, the dataclass documents every field.
path: null
