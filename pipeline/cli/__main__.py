"""`python -m pipeline.cli ...` (what torchrun and the tests start): the same as `afmap ...`."""
import sys

from pipeline.cli import main

sys.exit(main())
