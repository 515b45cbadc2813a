#!/usr/bin/env python
"""The paper's blimp experiments (Fig. 3: online altitude learning; Fig. 4: +10 g).

A thin wrapper of ``torchgpvi train blimp`` (:mod:`torchgpvi.cli.train_blimp`);
the options are the same::

    python scripts/train_blimp.py --help
"""

import sys

from torchgpvi.cli.train_blimp import main

if __name__ == "__main__":
    sys.exit(main())
