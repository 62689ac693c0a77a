"""Where the tests find the public rigs and clips: `tests/data` in the repository (LICENSES.md
there; the DeepMimic humanoid and clips and the CMU walk are the package's bundled assets,
linked in), so a fresh clone tests itself."""

from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
assert (DATA / "deepmimic" / "humanoid3d.txt").is_file(), f"test data missing: {DATA}"
