import sys

from sphinx_lab.cli import main

sys.exit(main())
