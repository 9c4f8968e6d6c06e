import sys

from jaxleg._cli import main

sys.exit(main())
