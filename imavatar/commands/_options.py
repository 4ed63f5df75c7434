"""Command-line options: one --flag per field of a config dataclass, and options shared by several commands."""
from __future__ import annotations

import argparse
import sys
from dataclasses import fields, is_dataclass, replace

# why an older flag gave way (the text after the colon of its warning): one vocabulary across the commands
MESH_RES_WHY = "a marching-cubes grid is --mesh-res in every command, --res is always an image size"
GRID_WHY = "a marching-cubes grid is --mesh-res in every command"
RES_WHY = "an image size is --res in every command"
TRAIN_RENAME = {"resolution": "res", "tracing.mesh_resolution": "mesh_res"}  # TrainConfig fields -> those flags
TRUST_HELP = ("open checkpoints that are not plain tensors and values (those written before checkpoint version 2) "
              "with the full unpickler; it runs any code the file holds, so use it only for files you trust")


def add_trust_option(parser) -> None:
    """--trust-checkpoint: the one way to open a checkpoint that needs a full unpickler."""
    parser.add_argument("--trust-checkpoint", action="store_true", help=TRUST_HELP)


def add_set_option(parser, what: str) -> None:
    """--set NAME=VALUE (repeatable): expression and pose by the names the viewer's --set uses."""
    from imavatar.morphable.named import NAMES_SUMMARY

    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help=f"{what} (repeatable); NAME is one of {NAMES_SUMMARY} (radians, axis-angle "
                             "components about x/y/z)")


class DeprecatedFlag(argparse.Action):
    """A flag kept for old command lines: one warning line on stderr (once per parse, however often it is
    given), then it stores its value in `dest` or, with append=True, appends it there."""

    def __init__(self, option_strings, dest, use: str, why: str, append: bool = False, **kwargs):
        super().__init__(option_strings, dest, **kwargs)
        self.use, self.why, self.append = use, why, append

    def __call__(self, parser, namespace, values, option_string=None):
        warned = namespace.__dict__.setdefault("_deprecated_warned", set())
        if option_string not in warned:
            warned.add(option_string)
            print(f"{parser.prog}: warning: {option_string} is deprecated here, use {self.use}: {self.why}",
                  file=sys.stderr)
        if self.append:
            values = [*(getattr(namespace, self.dest, None) or []), values]
        setattr(namespace, self.dest, values)


def add_deprecated_alias(parser, old: str, new: str, why: str) -> None:
    """`old` as a hidden alias of the already added flag `new`: it sets what `new` sets, with a warning."""
    like = parser._option_string_actions[new]
    parser.add_argument(old, action=DeprecatedFlag, use=new, why=why, dest=like.dest, type=like.type,
                        nargs=like.nargs, choices=like.choices, metavar=like.metavar, default=argparse.SUPPRESS,
                        help=argparse.SUPPRESS)


def add_mesh_res_option(parser, default: int, help: str) -> None:
    """--mesh-res (a marching-cubes grid, as in every command) and the older --res it replaces here."""
    parser.add_argument("--mesh-res", type=int, default=default, help=f"{help} (default {default})")
    add_deprecated_alias(parser, "--res", "--mesh-res", MESH_RES_WHY)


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


def add_legacy_param_flags(parser) -> None:
    """The older --expression INDEX=VALUE and --pose JOINT=x,y,z of `head` and `mesh`, kept working beside --set."""
    parser.add_argument("--expression", action=DeprecatedFlag, use="--set exprK=VALUE", append=True, default=[],
                        why="one NAME=VALUE syntax for expression and pose, as in the viewer", help=argparse.SUPPRESS)
    parser.add_argument("--pose", action=DeprecatedFlag, use="--set JOINT_pitch=X --set JOINT_yaw=Y --set JOINT_roll=Z",
                        append=True, default=[], why="one NAME=VALUE syntax for expression and pose, as in the viewer "
                                                     "(JOINT head is FLAME's global)", help=argparse.SUPPRESS)


def param_sets(args) -> list[tuple[str, float]]:
    """The named values of --expression and --pose (older flags, applied first), then of --set."""
    from imavatar.morphable.named import legacy_sets, parse_sets

    return legacy_sets(args.expression, args.pose) + parse_sets(args.set)
