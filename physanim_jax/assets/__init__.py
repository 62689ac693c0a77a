"""Bundled assets (see ATTRIBUTION.md): the default character needs no extra files."""

from pathlib import Path

ASSETS = Path(__file__).resolve().parent
DEFAULT_CHARACTER = ASSETS / "cmu_131_01_walk.bvh"
