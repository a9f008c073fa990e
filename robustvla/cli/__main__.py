import sys

from robustvla.cli import main

sys.exit(main())
