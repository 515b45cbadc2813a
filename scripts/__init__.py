"""Repository tooling that renders the docs (not installed: the wheel holds ``torchgpvi`` only)."""
