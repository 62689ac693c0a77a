# The bundled CMU 131_01 walk (path null). Another character: rig.path=FILE [rig.motions=[CLIP,...]].
# BVH, USD or DeepMimic character file; None: the bundled CMU walk.
path: null
# Extra clips of the same rig (required for a DeepMimic character).
motions: []
# Metres per file unit; None reads it from the file or guesses it from the height.
scale: null
