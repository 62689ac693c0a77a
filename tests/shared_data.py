"""Where the tests find the public rigs and clips: `../shared/data` beside the project root."""

from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
assert DATA.is_dir(), f"test data missing: {DATA} (the shared/ checkout belongs beside the project)"
