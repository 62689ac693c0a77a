"""The target animation rig: a trained policy's simulation mapped back onto the original
character's skeleton, written as BVH or USD animation."""
