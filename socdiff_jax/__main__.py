"""`python -m socdiff_jax` runs the `socdiff` command line."""
import sys

from socdiff_jax.cli import main

sys.exit(main())
