"""One error type for every problem a user can cause.

Messages are one line and name the file, frame or field and what was expected,
so the CLI can print them without a traceback.
"""


class ImavatarError(Exception):
    """A clear, user-facing error (bad input, missing file, incompatible checkpoint)."""


def require(cond: bool, message: str) -> None:
    """Raise ImavatarError(message) unless cond holds."""
    if not cond:
        raise ImavatarError(message)
