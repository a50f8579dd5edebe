"""`python -m mjx_toolgym.play`."""

import sys

from mjx_toolgym.play.cli import main

sys.exit(main())
