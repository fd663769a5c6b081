import sys

from services.registry.shell import main

sys.exit(main())
