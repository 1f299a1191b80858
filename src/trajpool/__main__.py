"""``python -m trajpool`` (used by ``torchrun -m trajpool train …``)."""

import sys

from trajpool.cli import main

sys.exit(main())
