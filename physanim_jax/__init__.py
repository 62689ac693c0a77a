"""physanim-jax: physics-based character animation controllers from a rigged, animated character."""

__version__ = "0.1.0"
