import sys

from sylva.cli import main

sys.exit(main())
