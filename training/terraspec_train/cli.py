"""The `terraspec-train` command line."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _fixtures(a: argparse.Namespace) -> None:
    from terraspec_train.fixtures import write_fixtures

    paths = write_fixtures(a.dir, a.seed)
    print(f"wrote {len(paths)} contract fixtures to {a.dir}: {' '.join(p.name for p in paths)}")


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="terraspec-train", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)
    f = sub.add_parser("make-contract-fixtures", help="write contract-v1 ONNX fixtures (valid + broken)")
    f.add_argument("dir", type=Path)
    f.add_argument("--seed", type=int, default=0)
    f.set_defaults(func=_fixtures)
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the process exit code."""
    args = _parser().parse_args(argv)
    args.func(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
