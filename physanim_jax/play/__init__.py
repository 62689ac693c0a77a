"""Playing a trained policy: its rollout from a clip frame or a joystick script (`rollout`), the
simulation mapped back onto the original character's skeleton (the target animation rig,
through `ragdoll.mapping`) and written as BVH, USD or glTF (`write`), rendered offscreen
(`render`), shown in a browser (`view`), and the kinematic preview (`preview`)."""
