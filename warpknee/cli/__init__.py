"""The ``warpknee`` command: one module per command (DESIGN.md, "Layout")."""

from __future__ import annotations

import argparse
import sys

from warpknee.cli import bench, config, mesh, muscles, solve, stance, study, validate

COMMANDS = (stance, study, validate, solve, muscles, mesh, bench, config)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="warpknee", description="Knee biomechanics in gait with Warp FE kernels.")
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, RuntimeError, FileNotFoundError, KeyError) as exc:
        print(f"warpknee: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
