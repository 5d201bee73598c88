"""The ``warpknee`` command: one module per command (DESIGN.md, "Layout")."""

from __future__ import annotations

import argparse
import sys

from warpknee.cli import bench, cohort, config, mesh, muscles, report, solve, stance, study, validate
from warpknee.cli.common import check_output_folder

COMMANDS = (stance, study, validate, solve, muscles, cohort, mesh, bench, report, config)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="warpknee", description="Knee biomechanics in gait with Warp FE kernels.")
    sub = p.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return p


INTERRUPTED = 130  # the shell's status for a command ended by Ctrl-C (128 + SIGINT)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if getattr(args, "out_is_folder", False) and args.out:  # checked before any work
            check_output_folder(args.out)
        return args.func(args)
    except KeyboardInterrupt:
        # what was finished is on disk (every output is written whole or not at all); a study
        # goes on with --resume
        print("warpknee: interrupted", file=sys.stderr)
        return INTERRUPTED
    except OSError as exc:  # a folder where a file should be, a read-only disk, a full one
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"warpknee: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except (ValueError, RuntimeError, KeyError) as exc:
        print(f"warpknee: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
