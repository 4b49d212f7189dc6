"""The one exception type for errors a user can cause."""


class MtsError(Exception):
    """A user-facing error carrying one line: what failed, where (file, topic, step), why.

    The CLI prints ``str(err)`` and exits non-zero; no traceback is shown.
    """

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(message.split()))


class OutputExistsError(MtsError):
    """An output that is there already and was not to be replaced. The library says so;
    how replacing is asked for (the CLI's --force) is said by the caller."""

    def __init__(self, path: object, detail: str = "") -> None:
        super().__init__(f"{path} exists{detail}")
        self.path = path
