"""The ``flexsync`` command line."""

from __future__ import annotations

import argparse
import sys

__all__ = ["main"]


def _reproduce(args: argparse.Namespace) -> int:
    from flexsync.reproduce import reproduce_paper

    out = reproduce_paper(args.out, t_end=args.t_end, dt=args.dt)
    print(f"Section V reproduced in {args.out}:")
    for path in out["files"]:
        print(f"  {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="flexsync",
        description="Consensus of networked flexible-joint robots over delayed channels.",
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    rep = sub.add_parser(
        "reproduce", help="reproduce the paper's Section V (Figures 2-6, summary tables)"
    )
    rep.add_argument("--out", default="results/paper", help="output folder (default: %(default)s)")
    rep.add_argument("--t-end", type=float, default=40.0, help="horizon [s] (default: 40)")
    rep.add_argument("--dt", type=float, default=1e-3, help="RK4 step [s] (default: 0.001)")
    rep.set_defaults(func=_reproduce)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``flexsync`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from flexsync import __version__

        print(__version__)
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
