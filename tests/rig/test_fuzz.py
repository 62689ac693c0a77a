"""Fuzzed BVH, USD, DeepMimic, FBX and glTF files: each is rejected with one bounded line naming
the file, or loads into a ragdoll that MuJoCo loads and steps with finite state.

The cases are `benchmarks/fuzz_importers.py`'s, generated here at collection time from the shared
data with a fixed seed: per format the fixed pathological files and RANDOM_CASES random mutations.
The benchmark runs more of them, each in a forked child under a timeout and a memory cap, where
a crash of native code (ufbx reads FBX) is its own outcome; here every case runs in-process (no
fork beside JAX's threads): 1,500 fuzzed FBX files crashed nothing in the benchmark.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from shared_data import DATA

from physanim_jax.rig.skeleton import LIMITS, RigImportError, name_list

_SPEC = importlib.util.spec_from_file_location("fuzz_importers", Path(__file__).resolve().parents[2] / "benchmarks" / "fuzz_importers.py")
fuzz = sys.modules.setdefault("fuzz_importers", importlib.util.module_from_spec(_SPEC))
_SPEC.loader.exec_module(fuzz)

SEED = 20240612
RANDOM_CASES = 50
CASES = [(fmt, i, case) for fmt in fuzz.FORMATS for i, case in enumerate(fuzz.cases(fmt, RANDOM_CASES, SEED, DATA))]


def outcome_of(case, folder: Path) -> tuple[str, str]:
    """`fuzz.judge`'s (outcome, detail) for the case."""
    rig, motions = fuzz.write_case(case, folder)
    return fuzz.judge(rig, motions, case.scale)


def test_at_least_80_cases_per_format():
    # RANDOM_CASES random mutations and 30 to 125 fixed pathological files each.
    for fmt in fuzz.FORMATS:
        assert sum(f == fmt for f, _, _ in CASES) >= 80, fmt


@pytest.mark.parametrize("case", [c for _, _, c in CASES], ids=[f"{fmt}-{i:03d}" for fmt, i, _ in CASES])
def test_fuzzed_file_is_rejected_in_one_line_or_stable(tmp_path, case):
    outcome, detail = outcome_of(case, tmp_path)
    assert outcome in fuzz.PASSING, f"[{case.what}] {outcome}: {detail}"


@pytest.mark.parametrize(
    "case", [pytest.param(case, id=f"{fmt}-{case.rig}") for fmt in fuzz.FORMATS for case in fuzz.bases(DATA)[fmt]]
)
def test_unmutated_base_files_build(tmp_path, case):
    outcome, detail = outcome_of(case, tmp_path)
    assert outcome == "accepted", detail


def test_error_message_is_one_bounded_line():
    e = RigImportError("/some/file.bvh", "first line\nsecond line " + "x" * 10_000, where="line 3\n")
    msg = str(e)
    assert "\n" not in msg and msg.startswith("/some/file.bvh (line 3): first line second line xxx")
    assert len(msg) <= len("/some/file.bvh") + LIMITS.max_message and msg.endswith("...")


def test_name_list_is_bounded():
    assert name_list([f"j{i}" for i in range(10_000)]) == "['j0', 'j1', 'j2', ... 9,997 more]"
    assert name_list(["a", "b"]) == "['a', 'b']"
    assert len(name_list(["x" * 5000] * 3)) < 200
