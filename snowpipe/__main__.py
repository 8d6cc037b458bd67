import sys

from snowpipe.cli import main

sys.exit(main())
