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


def choice(default, choices):
    """A config dataclass field that holds one of `choices`: check_choices checks it, the CLI offers them."""
    from dataclasses import field

    return field(default=default, metadata={"choices": tuple(choices)})


def check_choices(config) -> None:
    """Raise ImavatarError naming the flag when a field of dataclass `config` (or of one nested in it) declared
    with choice() holds another value."""
    from dataclasses import fields, is_dataclass

    for f in fields(config):
        value, allowed = getattr(config, f.name), f.metadata.get("choices")
        if is_dataclass(value):
            check_choices(value)
        elif allowed is not None and value not in allowed:
            raise ImavatarError(f"--{f.name.replace('_', '-')} must be one of {', '.join(allowed)}, got '{value}'")
