"""``python -m torchrl_kdhp``: the same as ``kdhp-train``."""
from torchrl_kdhp.cli import main

main()
