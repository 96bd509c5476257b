"""``python -m trainer ...``: the ``trainer`` command (:func:`trainer.cli.main`)."""

import sys

from trainer.cli import main

sys.exit(main())
