"""The ragdoll's forward kinematics in JAX (`ragdoll.kinematics`) against MuJoCo's own
(`mj_kinematics`, `mj_comPos`, `mj_comVel`) on each real character, at random poses and
velocities and at clip frames."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from physanim_jax.ragdoll.kinematics import frames, kinematics, make_tree
from physanim_jax.ragdoll.mapping import pose_to_qpos

FIELDS = ("xpos", "xmat", "xipos", "cvel", "subtree_com")


def _mujoco(model, qpos, qvel):
    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = qpos, qvel
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_comVel(model, data)
    return [getattr(data, k).reshape((model.nbody, 3, 3) if k == "xmat" else (model.nbody, -1)).copy() for k in FIELDS]


def test_kinematics_match_mujoco(character, rng):
    model = character.ragdoll.model
    tree = make_tree(model)
    ours = jax.jit(jax.vmap(lambda q, v: kinematics(tree, q, v)))
    qpos = np.tile(model.qpos0, (12, 1))
    qpos[:, :3] = rng.normal(size=(12, 3))
    quats = rng.normal(size=(12, 4))
    qpos[:, 3:7] = quats / np.linalg.norm(quats, axis=1, keepdims=True)
    qpos[:, 7:] = rng.uniform(-1.5, 1.5, (12, model.nq - 7))
    qvel = rng.normal(scale=3.0, size=(12, model.nv))
    got = ours(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32))
    for i in range(len(qpos)):
        want = _mujoco(model, qpos[i], qvel[i])
        for name, a, b in zip(FIELDS, got, want, strict=True):  # float32 against MuJoCo's float64
            np.testing.assert_allclose(np.asarray(a[i]), b, rtol=1e-5, atol=1e-5, err_msg=f"{character.name} {name}")


def test_frames_of_a_chain_are_those_of_the_whole_tree(character):
    """A tree built for some bodies (the feet's chain) holds them and their ancestors alone,
    and places them where the whole tree does, at a clip frame."""
    ragdoll, motion = character.ragdoll, character.motions[0]
    model = ragdoll.model
    leaf = max(range(1, model.nbody), key=lambda b: len(_ancestors(model, b)))
    chain = make_tree(model, [leaf])
    assert chain.ids == tuple(sorted(_ancestors(model, leaf)))
    t = len(motion.rotations) // 2
    qpos = jnp.asarray(pose_to_qpos(ragdoll, motion.translations[t, 0], motion.rotations[t]), jnp.float32)
    whole = frames(make_tree(model), qpos)
    part = frames(chain, qpos)
    for a, b in zip(part, whole, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b)[np.asarray(chain.ids) - 1], atol=1e-6)


def test_a_model_without_a_free_root_is_refused():
    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><joint type='hinge'/><geom size='.1'/></body></worldbody></mujoco>")
    with pytest.raises(ValueError, match="free joint"):
        make_tree(model)


def _ancestors(model, body: int) -> set[int]:
    out = set()
    while body > 0:
        out.add(body)
        body = int(model.body_parentid[body])
    return out
