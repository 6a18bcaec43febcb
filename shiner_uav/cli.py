"""The `shiner-uav` command line: parses, then hands over to one command module."""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import NoReturn, Sequence

from shiner_uav.config import ConfigError, UsageError

COMMANDS = ["sim", "theory", "bench", "agent", "field", "keys", "swarm", "preflight"]  # each command module adds its name here


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="shiner-uav", description=__doc__)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=OneLineParser)
    sub.required = True
    for name in COMMANDS:
        importlib.import_module(f"shiner_uav.commands.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except (ConfigError, UsageError) as exc:
        print(f"shiner-uav {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"shiner-uav {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
