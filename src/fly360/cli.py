"""The fly360 command. Each sub-command lives next to the code it drives and registers itself here."""

from __future__ import annotations

import argparse
import importlib
import sys

from fly360.errors import Fly360Error
from fly360.flags import Parser
from fly360.runs import provenance

# Modules exposing ``register(subparsers)``; each adds its sub-commands with ``set_defaults(func=...)``.
COMMAND_MODULES = (
    "fly360.scene.cli",
    "fly360.render.cli",
    "fly360.demo",
    "fly360.policies.cli",
    "fly360.train.cli",
    "fly360.bench.cli",
    "fly360.deploy.cli",
    "fly360.perception.train_depth",
    "fly360.perception.cli",
    "fly360.doctor",
)


DESCRIPTION = (
    "Fly360: omnidirectional obstacle avoidance within drone view. Simulator, renderer, policies, training, "
    "the paper's benchmark, perception and deployment. 'fly360 COMMAND --help' describes each command."
)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="fly360", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a sub-package still being written must not break the others
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # --help, or a bad argument (its one-line message is already on stderr)
        return int(exc.code or 0)
    provenance.COMMAND = ["fly360", *(sys.argv[1:] if argv is None else argv)]  # what results record
    try:
        return int(args.func(args) or 0)
    except (Fly360Error, OSError) as exc:  # bad input, or a file the system refused: one line, no traceback
        print(f"fly360 {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
