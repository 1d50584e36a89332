"""``python -m skyfire``: the ``skyfire`` command line."""
import sys

from skyfire.pipelines.cli import main

if __name__ == "__main__":  # not when a Dask worker process imports the main module again
    sys.exit(main())
