"""``python -m flapshell``: the ``flapshell`` command (:func:`flapshell.cli.main`)."""

import sys

from flapshell.cli import main

sys.exit(main())
