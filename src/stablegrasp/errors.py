"""The one error type for bad input, and how the command line reports it.

Everything a user hands us (a cloud, a mesh, a grasp file, a parameter file) is validated at the
boundary and, when wrong, raises :class:`InputError`: a one-line message naming the file and the
problem. The CLI prints it to stderr and exits non-zero, with no traceback.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Iterator


class InputError(ValueError):
    """Bad user input: ``str(err)`` is one line, ``<file>: <problem>``."""

    def __init__(self, source: str | Path | None, problem: str):
        self.source = None if source is None else str(source)
        self.problem = " ".join(str(problem).split())
        super().__init__(self.problem if self.source is None else f"{self.source}: {self.problem}")


@contextlib.contextmanager
def about(source: str | Path) -> Iterator[None]:
    """Inside the block, an :class:`InputError` that names no file is about ``source``: it is
    raised again naming it (library code that checks an array cannot know its file)."""
    try:
        yield
    except InputError as err:
        if err.source is not None:
            raise
        raise InputError(source, err.problem) from None
