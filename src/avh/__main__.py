"""``python -m avh`` (and ``torchrun --nproc_per_node N -m avh train ...``) runs the command line."""

from avh.cli import main

main()
