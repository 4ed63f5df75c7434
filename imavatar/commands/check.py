"""`imavatar check`: validate a dataset folder and print what it holds."""
from __future__ import annotations

HELP = "validate a dataset (a sequence folder or a folder of sequences) and print a summary"


def add_arguments(parser) -> None:
    parser.add_argument("dir", metavar="DIR", help="a sequence folder (with flame_params.json) or a folder of them")
    parser.add_argument("--sequence", action="append", default=None, metavar="NAME",
                        help="check only DIR/NAME (repeatable)")
    parser.add_argument("--json-name", default="flame_params.json", help="name of the parameter file")
    parser.add_argument("--quick", action="store_true", help="read image headers only instead of every pixel")


def _sequence_dirs(root, names, json_name):
    from pathlib import Path

    from ..errors import ImavatarError

    root = Path(root)
    if not root.is_dir():
        raise ImavatarError(f"{root}: folder not found")
    if names:
        return [root / n for n in names]
    if (root / json_name).is_file():
        return [root]
    subs = sorted(p for p in root.iterdir() if p.is_dir() and (p / json_name).is_file())
    if not subs:
        raise ImavatarError(f"{root}: no {json_name} here or in any sub-folder (not a dataset)")
    return subs


def run(args) -> int:
    import sys

    from ..data.format import read_sequence
    from ..data.summary import format_summary, summarize
    from ..errors import ImavatarError

    failed = 0
    dirs = _sequence_dirs(args.dir, args.sequence, args.json_name)
    for i, d in enumerate(dirs):
        if i:
            print()
        try:
            seq = read_sequence(d, json_name=args.json_name, check_images="header" if args.quick else "full",
                                progress=True)
            print(format_summary(summarize(seq, mask_stats=not args.quick)))
        except ImavatarError as err:
            failed += 1
            print(f"sequence {d.name}  ({d})\n  UNUSABLE", flush=True)
            print(f"imavatar check: error: {err}", file=sys.stderr, flush=True)
    if len(dirs) > 1:
        print(f"\n{len(dirs) - failed} of {len(dirs)} sequence(s) usable")
    return 2 if failed else 0
