"""The rig formats by name and the file suffixes each reads and writes: one table the loader,
the writers and the command line read (no reader is imported here: pxr and ufbx load slowly)."""

from __future__ import annotations

READ_SUFFIXES = {
    "bvh": (".bvh",),
    "usd": (".usd", ".usda", ".usdc", ".usdz"),
    "fbx": (".fbx",),
    "gltf": (".glb", ".gltf"),
    "deepmimic": (".txt", ".json"),
}
"""What `loaders.load` reads, by format: the suffix chooses."""

MULTI_CLIP_READERS = {"usd": ("physanim_jax.rig.usd", "load_usd"), "fbx": ("physanim_jax.rig.fbx", "load_fbx"), "gltf": ("physanim_jax.rig.gltf", "load_gltf")}
"""The formats whose files hold a rig and any number of clips, and add clips to each other's
rigs: (module, `load_<format>(path, scale=...) -> (rig, motions)`)."""

MESH_READERS = {"usd": ("physanim_jax.rig.usd", "read_skinned_meshes"), "gltf": ("physanim_jax.rig.gltf", "read_skinned_meshes")}
"""The formats whose skinned meshes are read (`loaders.load_skinned_meshes`): (module,
`read_skinned_meshes(rig) -> [rig.mesh.SkinnedMesh]`). FBX meshes are not read yet."""

WRITE_SUFFIXES = {"bvh": (".bvh",), "usd": (".usda", ".usdc", ".usd"), "gltf": (".glb", ".gltf")}
"""What the writers write (`bvh.save_bvh`, `usd.save_usd`, `gltf.save_gltf`), by format."""
