import sys

from deglare.cli import main

sys.exit(main())
