"""The one error type a stage raises for bad input, printed as a single clear line."""

from __future__ import annotations


class InputError(Exception):
    """Bad input: names the file, the record (or key) and the problem.

    ``str(err)`` is ``FILE:RECORD: PROBLEM`` (``FILE: PROBLEM`` without a record); the CLI
    prints it as ``error: ...`` and exits with status 2, without a traceback.
    """

    def __init__(self, file: object, problem: str, record: object | None = None):
        self.file, self.problem, self.record = str(file), problem, record
        where = self.file if record is None else f"{self.file}:{record}"
        super().__init__(f"{where}: {problem}")
