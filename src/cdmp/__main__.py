"""``python -m cdmp ...`` (and ``torchrun --nproc_per_node N -m cdmp train ...``)."""

import sys

from cdmp.cli import main

sys.exit(main())
