import sys

from jaxleg.cli import main

sys.exit(main())
