#!/usr/bin/env python
"""Learn the paper's pendulum swing-up online (Algorithm 1), with TensorBoard logs.

A thin wrapper of ``torchgpvi train pendulum`` (:mod:`torchgpvi.cli.train_pendulum`);
the options are the same::

    python scripts/train_pendulum.py --help
"""

import sys

from torchgpvi.cli.train_pendulum import main

if __name__ == "__main__":
    sys.exit(main())
