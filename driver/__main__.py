import sys

from manylights.cli import main

sys.exit(main())
