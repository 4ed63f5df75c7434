"""Every command line the docs show parses with the real parsers, in today's flag vocabulary.

Read: README.md, docs/*.md and benchmarks/README.md, as they are when the test runs.

Command lines, parsed in full by imavatar.cli.build_parser() or viewer.app.build_parser():
- every line of a ``` block and of a 4-space indented block whose first word is `imavatar` or `imavatar-view`
  (also as `.venv/bin/imavatar`), or that runs `-m imavatar` / `-m viewer` (python, torchrun); a leading `$`
  and `NAME=value` environment words are skipped; other lines (`make ...`, `python script.py ...`) are not parsed;
- the inline code a table row's first cell starts with, when it is such a command (the Commands table).
Within a command line:
- a trailing `\\` joins the next line, and so does a following line indented deeper that is no command itself;
- ` # comment` to the end of a line is dropped, and a lone `|` outside brackets ends the command (a shell pipe);
- `[...]` marks an optional part: it is included; `A | B` inside brackets and `a|b` within a word are
  alternatives: the line is parsed once with the first of each and once more for every other alternative;
- a word in capitals (`DIR`, `N`, `SECONDS`) or in angle brackets (`<name>`) is a placeholder and parses as `1`;
- `...` stands for the rest of a command: the line is parsed without requiring the required arguments;
- the program and subcommand alone (`imavatar reproduce`) name the command: only the subcommand must exist.
Fragments, which name flags but are no whole command (only the names are checked):
- other inline code (it may wrap a line) that starts with such a command (`imavatar eval --floor`): every
  `--flag` must be one of that command's (none is checked where the subcommand is a placeholder: `imavatar <name>`);
- inline code starting with `--` in a table row whose first cell holds a command: a flag of that command.
A flag given under its deprecated name fails either way (its warning is the failure): the docs show today's
vocabulary.
"""
from __future__ import annotations

import argparse
import contextlib
import functools
import io
import os
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROGRAMS = {"imavatar": "imavatar", "imavatar-view": "viewer"}
MODULES = {"imavatar": "imavatar", "viewer": "viewer"}  # `-m NAME`
PLACEHOLDER = re.compile(r"[A-Z][A-Z0-9_]*|<[^<>]+>")
INLINE = re.compile(r"`([^`]+)`")


def doc_files() -> list[Path]:
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), ROOT / "benchmarks" / "README.md"]
    return [f for f in files if f.is_file()]


# ---------------------------------------------------------------------------- finding command lines
def command_of(words: list[str]) -> tuple[str, list[str]] | None:
    """(program, its arguments) when the words run imavatar or the viewer, else None."""
    while words and (words[0] == "$" or re.fullmatch(r"\w+=\S*", words[0])):
        words = words[1:]
    name = os.path.basename(words[0]) if words and (words[0] in PROGRAMS or "bin/" in words[0]) else None
    if name in PROGRAMS:  # imavatar, .venv/bin/imavatar; not ~/.cache/imavatar
        return PROGRAMS[name], words[1:]
    for i, word in enumerate(words[:-1]):
        if word == "-m" and words[i + 1] in MODULES:
            return MODULES[words[i + 1]], words[i + 2:]
    return None


def split_words(text: str) -> list[str]:
    """Shell words, with brackets and a lone `|` as words of their own."""
    text = re.sub(r"(?:^|\s)#.*$", "", text.replace("\\|", "|"))
    text = re.sub(r"([\[\]])", r" \1 ", text)
    try:
        return shlex.split(text)
    except ValueError:
        return text.split()


def code_lines(lines: list[str]):
    """(line number, text, indentation) of the lines of ``` blocks and 4-space indented blocks."""
    fenced, indented, previous_blank = False, False, True
    for number, line in enumerate(lines, 1):
        blank = not line.strip()
        if line.lstrip().startswith("```"):
            fenced, indented = not fenced, False
        elif fenced:
            yield number, line, len(line) - len(line.lstrip())
        else:
            indented = line.startswith("    ") and not blank and (previous_blank or indented)
            if indented:
                yield number, line, len(line) - len(line.lstrip())
        previous_blank = blank


def block_commands(lines: list[str]):
    """(line number, text) of each command line in the code blocks, continuations joined."""
    current = None  # [number, text, indentation, open to a `\` continuation]
    for number, line, indent in code_lines(lines):
        text = re.sub(r"(?:^|\s)#.*$", "", line).strip()  # before joining: a comment ends its own line only
        starts = command_of(split_words(text)) is not None
        if current and (current[3] or (indent > current[2] and not starts)):
            current[1] = current[1].rstrip("\\ ") + " " + text
            current[3] = text.endswith("\\")
            continue
        if current:
            yield current[0], current[1]
        current = [number, text, indent, text.endswith("\\")] if starts else None
    if current:
        yield current[0], current[1]


def table_cells(line: str) -> list[str]:
    return [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]


def markdown_items(path: Path):
    """('command' | 'fragment' | 'flags', line number, text, the row's command) of everything to check."""
    lines = path.read_text().splitlines()
    for number, text in block_commands(lines):
        yield "command", number, text, None
    in_code = set(n for n, _, _ in code_lines(lines))
    prose = []
    for number, line in enumerate(lines, 1):
        if number in in_code or line.lstrip().startswith("```"):
            prose.append("")
        elif line.lstrip().startswith("|"):
            prose.append("")
            yield from table_row(number, line)
        else:
            prose.append(line)
    text = "\n".join(prose)
    for m in INLINE.finditer(text):
        if "\n\n" not in m.group(1) and command_of(split_words(m.group(1))):
            yield "fragment", text.count("\n", 0, m.start()) + 1, " ".join(m.group(1).split()), None


def table_row(number: int, line: str):
    cells = table_cells(line)
    spans = [(i, s) for i, cell in enumerate(cells) for s in INLINE.findall(cell)]
    row_command = None
    if cells and cells[0].startswith("`") and command_of(split_words(spans[0][1])):
        row_command = spans[0][1]
        yield "command", number, row_command, None
        spans = spans[1:]
    for _, span in spans:
        if command_of(split_words(span)):
            yield "fragment", number, span, None
        elif span.startswith("--") and row_command:
            yield "flags", number, span, row_command


# ---------------------------------------------------------------------------- alternatives and placeholders
def tree(words: list[str]) -> list:
    """Words and optional parts: a part is a list of alternatives, each a list like the whole."""
    stack = [[[]]]
    for word in words:
        if word == "[":
            stack.append([[]])
        elif word == "]":
            assert len(stack) > 1, "a ']' without its '['"
            part = stack.pop()
            stack[-1][-1].append(part)
        elif word == "|" and len(stack) > 1:
            stack[-1].append([])
        elif word == "|":
            break  # a shell pipe: the command ends here
        else:
            stack[-1][-1].append(word)
    assert len(stack) == 1, "a '[' without its ']'"
    return stack[0][0]


def variants(items: list) -> list[list[str]]:
    """The first alternative everywhere, then one variant per other alternative (nested ones included)."""
    options = [item_variants(item) for item in items]
    base = [option[0] for option in options]
    out = [base]
    for i, option in enumerate(options):
        out += [base[:i] + [alternative] + base[i + 1:] for alternative in option[1:]]
    return [[word for part in variant for word in part] for variant in out]


def item_variants(item) -> list[list[str]]:
    if isinstance(item, str):
        return [[w] for w in item.split("|")] if "|" in item and item.strip("|") else [[item]]
    return [variant for alternative in item for variant in variants(alternative)]


def concrete(words: list[str]) -> list[str]:
    return ["1" if PLACEHOLDER.fullmatch(w) else w for w in words if w != "..."]


# ---------------------------------------------------------------------------- the real parsers
@functools.lru_cache(maxsize=None)
def build(program: str, optional_in: str | None = None) -> argparse.ArgumentParser:
    """The program's parser, built once (parsing leaves it as it was); with optional_in, another one whose top level
    and `optional_in` subcommand require nothing (for lines with `...`)."""
    if program == "viewer":
        from viewer.app import build_parser
    else:
        from imavatar.cli import build_parser
    parser = build_parser()
    if optional_in is not None:
        for p in {parser, subcommand_parser(parser, optional_in or None) or parser}:
            for action in p._actions:
                if not isinstance(action, argparse._SubParsersAction):
                    action.required = False
    return parser


def subcommand_parser(parser: argparse.ArgumentParser, name: str | None):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action.choices.get(name)
    return parser


def deprecated(action) -> bool:
    from imavatar.commands._options import DeprecatedFlag

    return isinstance(action, DeprecatedFlag)


def parse_error(program: str, words: list[str], require: bool) -> str | None:
    """argparse's complaint about the words (or a deprecation warning), None when they parse cleanly."""
    parser = build(program) if require else build(program, words[0] if words else "")
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            parser.parse_args(words)
        except SystemExit as stop:
            if stop.code:
                return err.getvalue().strip().splitlines()[-1]
    return err.getvalue().strip() or None


def check_command(text: str) -> list[str]:
    program, args = command_of(split_words(text))
    items = tree(args)
    words = [w for w in items if isinstance(w, str)]
    if program == "imavatar" and len(words) == len(items) == 1:  # `imavatar reproduce`: names the command
        return [] if subcommand_parser(build(program), words[0]) else [f"no command '{words[0]}'"]
    require = "..." not in args
    errors = [parse_error(program, concrete(v), require) for v in variants(items)]
    return sorted({e for e in errors if e})


def check_flags(text: str, row_command: str | None) -> list[str]:
    program, args = command_of(split_words(row_command or text))
    if program == "imavatar" and args and PLACEHOLDER.fullmatch(args[0]):
        return []
    parser = build(program)
    target = subcommand_parser(parser, args[0] if args else None) or parser
    if program == "imavatar" and args and not args[0].startswith("-") and target is parser:
        return [f"no command '{args[0]}'"]
    flags = [w.split("=", 1)[0] for w in split_words(text) if w.startswith("--")]
    actions = target._option_string_actions
    return [f"{f}: {'deprecated, use ' + actions[f].use if f in actions else 'no such flag'}"
            for f in flags if f not in actions or deprecated(actions[f])]


def all_items():
    for path in doc_files():
        for kind, number, text, row_command in markdown_items(path):
            yield f"{path.relative_to(ROOT)}:{number}", kind, text, row_command


def test_the_docs_have_command_lines_to_check():
    kinds = {(where.split(":")[0], kind) for where, kind, _, _ in all_items()}
    assert ("README.md", "command") in kinds and ("README.md", "flags") in kinds
    assert ("docs/preprocess.md", "command") in kinds


def test_every_documented_command_line_parses():
    failures = []
    for where, kind, text, row_command in all_items():
        problems = check_command(text) if kind == "command" else check_flags(text, row_command)
        failures += [f"{where}: `{text}`: {p}" for p in problems]
    assert not failures, "\n".join(failures)


@pytest.mark.parametrize("text, expected", [
    ("imavatar mesh run/ckpt.pt --out m.ply [--mesh-res 64]", []),
    ("imavatar mesh run/ckpt.pt --out m.ply --res 64", ["deprecated here"]),
    ("imavatar reproduce --out r --method imavatar", ["unrecognized arguments: --method"]),
    ("imavatar preprocess v.mp4 --out d [--flame m.pkl | --subject builtin:space|builtin:K] --preview png|gif",
     ["argument --preview: invalid choice: 'gif'"]),
    ("imavatar eval builtin:0 ...", []),
    ("imavatar train --data DIR", ["the following arguments are required: --out"]),
    ("imavatar reproduce", []),
])
def test_the_rules_on_examples(text, expected):
    problems = check_command(text)
    assert len(problems) == len(expected) and all(e in p for e, p in zip(expected, problems))


def test_continuations_comments_and_fragments(tmp_path):
    doc = tmp_path / "doc.md"
    doc.write_text("```\nmake demo\nimavatar train --data d \\\n    --out r --minutes 1   # a comment\n"
                   "imavatar-view b --headless\n     --out x.png\n```\n\n| `imavatar head --out h.ply` | "
                   "`--set expr0=1`, `--pose jaw=0,0,0` |\n\nProse `imavatar eval --floor\n--flor`.\n")
    items = [(kind, number, text) for kind, number, text, _ in markdown_items(doc)]
    assert items[:2] == [("command", 3, "imavatar train --data d --out r --minutes 1"),
                         ("command", 5, "imavatar-view b --headless --out x.png")]
    assert ("command", 9, "imavatar head --out h.ply") in items and ("flags", 9, "--set expr0=1") in items
    assert ("fragment", 11, "imavatar eval --floor --flor") in items
    assert check_flags("--pose jaw=0,0,0", "imavatar head --out h.ply") == [
        "--pose: deprecated, use --set JOINT_pitch=X --set JOINT_yaw=Y --set JOINT_roll=Z"]
    assert check_flags("imavatar eval --floor --flor", None) == ["--flor: no such flag"]
