"""Command-line options: one --flag per field of a config dataclass, and options shared by several commands."""
from __future__ import annotations

import argparse
from dataclasses import fields, is_dataclass, replace

TRUST_HELP = ("open checkpoints that are not plain tensors and values (those written before checkpoint version 2) "
              "with the full unpickler; it runs any code the file holds, so use it only for files you trust")


def add_trust_option(parser) -> None:
    """--trust-checkpoint: the one way to open a checkpoint that needs a full unpickler."""
    parser.add_argument("--trust-checkpoint", action="store_true", help=TRUST_HELP)


def add_config_arguments(parser, default, rename: dict | None = None, only=None, skip=(), prefix: str = "") -> None:
    """One --flag per field of the dataclass instance `default`, fields of nested dataclasses included (flat
    flags: two fields of one name collide in argparse). The field's docstring is its help, its value in
    `default` the default shown, its choice() values the choices. `rename` (field -> flag name), `only` and
    `skip` name fields by path ("train.seed"). Flags not given parse to None: config_from_args keeps defaults."""
    docs, rename = field_docs(type(default)), rename or {}
    for f in fields(default):
        value, dest = getattr(default, f.name), prefix + f.name
        if dest in skip or (only is not None and dest not in only and not is_dataclass(value)):
            continue
        if is_dataclass(value):
            add_config_arguments(parser, value, rename, only, skip, dest + ".")
            continue
        name, doc = rename.get(dest, f.name), docs.get(f.name, "").replace("%", "%%")
        flag, choices = "--" + name.replace("_", "-"), f.metadata.get("choices")
        if isinstance(value, bool):
            parser.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, help=doc)
            continue
        is_tuple = isinstance(value, tuple)
        kind = type(value[0]) if is_tuple else {"int": int, "float": float}.get(f.type.split(" |")[0], str)
        shown = " ".join(map(str, value)) if is_tuple else value
        parser.add_argument(flag, dest=dest, type=kind, nargs=len(value) if is_tuple else None, choices=choices,
                            metavar=None if choices else name.upper(),
                            help=doc if value is None else f"{doc} (default {shown})")


def config_from_args(args, default, prefix: str = ""):
    """`default` with the fields whose flags (add_config_arguments) were given replaced."""
    changes = {}
    for f in fields(default):
        value, given = getattr(default, f.name), getattr(args, prefix + f.name, None)
        if is_dataclass(value):
            changes[f.name] = config_from_args(args, value, f"{prefix}{f.name}.")
        elif given is not None:
            changes[f.name] = tuple(given) if isinstance(value, tuple) else given
    return replace(default, **changes)


def field_docs(cls) -> dict:
    """{field name: the docstring written under it} of a dataclass (nerfstudio's style of field help)."""
    import ast
    import inspect
    import textwrap

    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
    return {a.target.id: str(b.value.value) for a, b in zip(body, body[1:])
            if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant)}
