"""``python -m place_addon import-bvh FOLDER --out LIB.npz [--fps 30] [--label take=cluster]``.

Contract
--------
``add_subparser(subparsers)`` registers the ``import-bvh`` sub-command on an
``argparse`` sub-parser collection (its handler is stored as ``func``);
``main(argv) -> int`` parses ``argv`` (without the program name) on its own.
Exit codes: 0 when a library was written (the per-take report goes to
stdout), 2 for bad input — a missing folder, no usable take, a malformed
option — with one line on stderr saying what is wrong and no file written.
Bad input never produces a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys

__all__ = ["add_subparser", "main", "run"]

COMMAND = "import-bvh"


def _pairs(values, what: str, parse=str) -> dict:
    out = {}
    for item in values or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise ValueError(f"--{what} {item!r}: expected TAKE=VALUE")
        try:
            out[key.strip()] = parse(value.strip())
        except ValueError:
            raise ValueError(f"--{what} {item!r}: {value.strip()!r} is not a valid value") from None
    return out


def _configure(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("folder", help="folder of .bvh takes; sub-folders name action clusters "
                                       "(point/a.bvh → action:point)")
    parser.add_argument("--out", required=True, help="library file to write (.npz)")
    parser.add_argument("--fps", type=float, default=None,
                        help="frame rate of the library's clips (default 30)")
    parser.add_argument("--label", action="append", metavar="TAKE=CLUSTER",
                        help="treat a take as an example of an action cluster (repeatable); "
                             "CLUSTER 'locomotion' forces segmentation")
    parser.add_argument("--stroke", action="append", metavar="TAKE=FRAME",
                        help="override the detected stroke frame of an action take "
                             "(frame number of the source file)")
    parser.add_argument("--strict", action="store_true",
                        help="fail when any take is unusable instead of skipping it")
    parser.add_argument("--quiet", action="store_true", help="print only the summary line")
    parser.set_defaults(func=run)
    return parser


def add_subparser(subparsers) -> argparse.ArgumentParser:
    """Register ``import-bvh`` on ``parser.add_subparsers()``'s result."""
    return _configure(subparsers.add_parser(COMMAND, help="turn a folder of BVH motion capture "
                                                          "into a motion library"))


def run(args) -> int:
    from .importer import MotionImportError, import_bvh_folder
    from .library import LibraryError

    def fail(msg: str) -> int:
        print(f"{COMMAND}: error: {msg}", file=sys.stderr)
        return 2

    try:
        labels = _pairs(args.label, "label")
        strokes = _pairs(args.stroke, "stroke", int)
    except ValueError as exc:
        return fail(str(exc))
    if args.fps is not None and not (args.fps > 0 and args.fps < 1e4):
        return fail(f"--fps must be a positive number, got {args.fps:g}")
    out_dir = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(out_dir):
        return fail(f"--out {args.out}: folder {out_dir} does not exist")
    lines = []
    try:
        result = import_bvh_folder(args.folder, out_path=args.out, action_labels=labels,
                                   fps=args.fps, stroke_frames=strokes, strict=args.strict,
                                   report=lines.append)
    except MotionImportError as exc:
        if exc.result is not None and not args.quiet:
            for line in exc.result.lines():
                print(line)
        return fail(str(exc).splitlines()[0])
    except (LibraryError, OSError) as exc:
        return fail(f"cannot write {args.out}: {exc}")
    if not args.quiet:
        for line in result.lines():
            print(line)
    counts = result.counts()
    print(f"{COMMAND}: wrote {args.out}: " + ", ".join(f"{v} {k}" for k, v in sorted(counts.items()))
          + f" in {result.seconds:.2f} s")
    return 0


def main(argv=None) -> int:
    parser = _configure(argparse.ArgumentParser(prog=f"python -m place_addon {COMMAND}",
                                                description=__doc__.splitlines()[0]))
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:       # argparse already printed its one-line usage error
        return int(exc.code or 0) if exc.code in (0, None) else 2
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
