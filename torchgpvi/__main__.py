"""``python -m torchgpvi ...`` runs the ``torchgpvi`` command (:mod:`torchgpvi.cli`)."""

import sys

from torchgpvi.cli import main

sys.exit(main())
