"""The one error type for bad input, and how the command line reports it.

Everything a user hands us (a cloud, a mesh, a grasp file, a parameter file) is validated at the
boundary and, when wrong, raises :class:`InputError`: a one-line message naming the file and the
problem. The CLI and the DVC stages (:func:`run_stage`) print it to stderr and exit with
``EXIT_BAD_INPUT``, with no traceback.
"""

from __future__ import annotations

import contextlib
import logging
import sys
from pathlib import Path
from typing import Callable, Iterator

#: The exit code of a command stopped by bad input.
EXIT_BAD_INPUT = 2

#: The exit code of a command that ran out of memory (see :func:`out_of_memory`).
EXIT_OUT_OF_MEMORY = 1

#: Seconds a service that the parameters name (an MLflow tracking server, a dask scheduler) has
#: to answer before a stage stops with one line (MLflow's client retries an absent server for
#: about four minutes, dask waits 30 s by default).
SERVICE_TIMEOUT = 10.0


def printable(name: str) -> str:
    """``name`` with what would not print as itself on one line (a newline, a byte that is no
    UTF-8) written as its escape, such as ``\\n``."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in name)


class InputError(ValueError):
    """Bad user input: ``str(err)`` is one line, ``<file>: <problem>`` (the file's name as
    :func:`printable` writes it; ``source`` keeps it as given)."""

    def __init__(self, source: str | Path | None, problem: str):
        self.source = None if source is None else str(source)
        self.problem = " ".join(str(problem).split())
        super().__init__(self.problem if self.source is None
                         else f"{printable(self.source)}: {self.problem}")

    def __reduce__(self):
        """Pickled with both arguments, so that one raised in a joblib worker process reaches
        the parent as itself (the default pickles the joined message alone, and the parent's
        unpickling of the worker's result then broke the whole process pool)."""
        return type(self), (self.source, self.problem)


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


def out_of_memory(err: MemoryError) -> str:
    """The one line that reports ``err``: an allocation larger than the machine allows, which a
    count of ``params.yaml`` or an input too large for it causes (the checks bound only what
    they can bound without knowing the machine)."""
    detail = " ".join(str(err).split()) or "an allocation failed"
    return f"out of memory: {detail}; a value of params.yaml or an input is too large for this machine"


def run_stage(main: Callable[[], object]) -> None:
    """Run a script's ``main`` (a DVC stage, ``stages/<name>.py``, or a benchmark) with INFO
    logging; bad input (a broken ``params.yaml``, an unreadable file) ends it with one line on
    stderr, ``<script>: error: <file>: <problem>``, and ``EXIT_BAD_INPUT``; running out of memory
    with one line too (:func:`out_of_memory`) and ``EXIT_OUT_OF_MEMORY``. Outputs are written
    atomically, so none is left half-written."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        main()
    except InputError as err:
        print(f"{Path(sys.argv[0]).stem}: error: {err}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT) from None
    except MemoryError as err:
        print(f"{Path(sys.argv[0]).stem}: error: {out_of_memory(err)}", file=sys.stderr)
        raise SystemExit(EXIT_OUT_OF_MEMORY) from None
