"""Command line: ``python -m place_addon plan ...`` and ``python -m place_addon import-bvh ...``.

Each sub-command's contract is in its module (``core/cli.py``, ``core/cli_import.py``).
Imports stay inside ``main`` so that start-up cost is measured by the commands.
"""
import argparse
import sys
import time


def main(argv=None) -> int:
    t0 = time.perf_counter()
    from .core import cli, cli_import

    parser = argparse.ArgumentParser(prog="python -m place_addon",
                                     description="PLACE for Blender: headless planning and library tools")
    sub = parser.add_subparsers(dest="command", required=True)
    cli.add_subparser(sub)
    cli_import.add_subparser(sub)
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:   # argparse printed its one-line usage error
        return 0 if exc.code in (0, None) else 2
    if args.command == cli.COMMAND:
        return args.func(args, {"imports": (time.perf_counter() - t0) * 1e3})
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
