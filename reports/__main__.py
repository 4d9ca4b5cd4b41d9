"""``python -m reports RUN_DIR [--out DIR]``: build a run directory's report (the CLI's ``harness report``)."""

from __future__ import annotations

import argparse
import sys

from harness.errors import HarnessError
from reports.build import build_report


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m reports", description=__doc__)
    parser.add_argument("run_dir", help="a run directory holding results.json")
    parser.add_argument("--out", default=None, metavar="DIR", help="output folder (default: RUN_DIR/report)")
    args = parser.parse_args(argv)
    try:
        print(build_report(args.run_dir, args.out))
    except HarnessError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
