"""``python -m spjctl`` is the ``spjctl`` command."""

from spjctl.cli import app

app(prog_name="spjctl")
