"""The package's error: a file or value that cannot be used, said in one line that names it.

Every error a user's input can cause (`RigImportError`, `StateMachineError`, `JoystickError`,
`CheckpointError`) is a `PhysanimError`: `path: problem` (or `path (where): problem`), the
problem's whitespace collapsed and cut to `MAX_PROBLEM` characters, so whatever a library said
about a hostile file stays one terminal line. The CLI prints it and exits with status 2.
"""

from __future__ import annotations

from typing import Any

MAX_PROBLEM = 300
"""Characters of an error's problem text (a value is quoted, never printed whole)."""


def one_line(text: Any, limit: int = MAX_PROBLEM) -> str:
    """`text` on one line (whitespace runs as one space), cut to `limit` characters with "..."."""
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


class PhysanimError(ValueError):
    """`path (where): problem` on one line of at most `limit` characters after the path;
    `path`, `where` and `problem` kept as attributes."""

    def __init__(self, path: Any, problem: Any, where: Any = None, limit: int = MAX_PROBLEM):
        self.path = str(path)
        self.where = one_line(where, limit // 3) if where else None
        loc = f" ({self.where})" if self.where else ""
        self.problem = one_line(problem, limit - len(loc) - 2)
        super().__init__(f"{self.path}{loc}: {self.problem}")


class CheckpointError(PhysanimError):
    """A checkpoint that cannot be read, or does not fit the run restoring it: one line, naming
    the folder or file (whatever orbax or TensorStore said, cut to one terminal line). Here,
    not in `checkpoints`, because the stored character (`character.Character`) raises it too."""
