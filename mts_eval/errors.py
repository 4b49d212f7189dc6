"""The one exception type for errors a user can cause."""


class MtsError(Exception):
    """A user-facing error carrying one line: what failed, where (file, topic, step), why.

    The CLI prints ``str(err)`` and exits non-zero; no traceback is shown.
    """

    def __init__(self, message: str) -> None:
        super().__init__(" ".join(message.split()))
