"""The one exception type for errors a user can cause, and how its lines name things."""


class MtsError(Exception):
    """A user-facing error carrying one line: what failed, where (file, topic, step), why.

    The CLI prints ``str(err)`` and exits non-zero; no traceback is shown. ``kind`` names
    errors a caller may answer in its own terms (the CLI: with a flag).
    """

    kind = ""

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(message.split()))


class OutputExistsError(MtsError):
    """An output that is there already and was not to be replaced. The library says so;
    how replacing is asked for (the CLI's --force) is said by the caller."""

    def __init__(self, path: object, detail: str = "") -> None:
        super().__init__(f"{path} exists{detail}")
        self.path = path


class UntrustedPickleError(MtsError):
    """A .pickle file that was not marked as trusted: unpickling runs the file's code.
    How trust is given (the CLI's --trust-pickle) is said by the caller."""

    kind = "untrusted-pickle"

    def __init__(self, path: object) -> None:
        super().__init__(f"{path}: .pickle files run code when loaded; it is read only if trusted")


def first_few(names: list[str], k: int = 3) -> str:
    """The first ``k`` of ``names`` for a one-line message, "..." for the rest."""
    return ", ".join(names[:k]) + (", ..." if len(names) > k else "")
