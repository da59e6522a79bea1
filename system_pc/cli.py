"""``system-pc``: the System-PC's command line (see `system_pc.process`)."""

from __future__ import annotations

import sys

from bridge.errors import BridgeError
from system_pc.errors import SystemPcError


def main(argv: list[str] | None = None) -> int:
    from system_pc.process import build_parser, run_command

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return run_command(args)
    except (SystemPcError, BridgeError, ValueError, OSError) as exc:
        if args.debug:
            raise
        print(f"system-pc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
