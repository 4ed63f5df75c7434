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


def check_options(kind, values: dict, what: str) -> None:
    """Raise ImavatarError naming `what` when `values` has keys that dataclass `kind` has no field for
    (configs read back from checkpoints and files)."""
    from dataclasses import fields

    known = {f.name for f in fields(kind)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ImavatarError(f"{what}: unknown {kind.__name__} option(s) {unknown}, expected some of {sorted(known)}")
