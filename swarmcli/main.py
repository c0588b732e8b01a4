"""The ``swarm`` command: one entry point, one subcommand module per job.

Subcommand modules are imported only when their subcommand runs, so ``swarm --help`` and the
scenario tools stay fast and never load torch.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from swarmcli.errors import RunFailed, UserError

# subcommand name -> module (each exposes add_parser(subparsers) and its handlers)
SUBCOMMANDS: dict[str, str] = {
    "scenario": "swarmcli.scenario_cmd",
    "simulate": "swarmcli.simulate_cmd",
    "sitl": "swarmcli.sitl_cmd",
    "train": "swarmcli.train_cmd",
    "export": "swarmcli.export_cmd",
    "evaluate": "swarmcli.evaluate_cmd",
    "compare": "swarmcli.compare_cmd",
    "fly": "swarmcli.fly_cmd",
}


class _Parser(argparse.ArgumentParser):
    """argparse with the project's one-line error style (``swarm: error: ...``, exit 2)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="swarm",
        description="SITL simulator for swarms of fixed-wing UAVs with RL path planning.",
    )
    parser.add_argument("--version", action="version", version="%(prog)s 0.1.0")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for module in SUBCOMMANDS.values():
        importlib.import_module(module).add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (0 ok, 1 a failed check or run, 2 bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args.func(args)
    except UserError as exc:
        print(f"swarm: error: {exc}", file=sys.stderr)
        return 2
    except RunFailed as exc:
        print(f"swarm: failed: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
