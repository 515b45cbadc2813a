#!/usr/bin/env python
"""Reproduce the paper's pendulum figures (Fig. 1, Fig. 2, GPDP) over seeds.

A thin wrapper of ``torchgpvi reproduce pendulum`` (:mod:`torchgpvi.cli.reproduce_pendulum`);
the options are the same::

    python scripts/reproduce_pendulum.py --help
"""

import sys

from torchgpvi.cli.reproduce_pendulum import main

if __name__ == "__main__":
    sys.exit(main())
