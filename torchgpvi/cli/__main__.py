"""``python -m torchgpvi.cli ...`` runs the ``torchgpvi`` command."""

import sys

from torchgpvi.cli import main

sys.exit(main())
