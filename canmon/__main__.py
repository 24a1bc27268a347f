import sys

from canmon.cli import main

sys.exit(main())
