"""``python -m istlung.cli``: the ``istlung`` command."""

import sys

from istlung.cli import main

sys.exit(main())
