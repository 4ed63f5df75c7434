"""Command-line options shared by several commands (and the viewer)."""
from __future__ import annotations

TRUST_HELP = ("open checkpoints that are not plain tensors and values (those written before checkpoint version 2) "
              "with the full unpickler; it runs any code the file holds, so use it only for files you trust")


def add_trust_option(parser) -> None:
    """--trust-checkpoint: the one way to open a checkpoint that needs a full unpickler."""
    parser.add_argument("--trust-checkpoint", action="store_true", help=TRUST_HELP)
