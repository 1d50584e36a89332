"""``python -m skyfire``: the ``skyfire`` command line."""
import sys

from skyfire.pipelines.cli import main

sys.exit(main())
