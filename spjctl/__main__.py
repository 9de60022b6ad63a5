"""``python -m spjctl`` is the ``spjctl`` command."""

from __future__ import annotations

import sys


def main() -> None:
    # Ctrl-C while the CLI's imports load (over a second on a busy machine) is before any driver
    # or log exists: say so in one line instead of a traceback from inside a library's import.
    try:
        from spjctl.cli import app
    except KeyboardInterrupt:
        sys.stderr.write("interrupted while starting; nothing was run\n")
        sys.exit(130)
    app(prog_name="spjctl")


if __name__ == "__main__":
    main()
