import sys

from services.dashboard.shell import main

sys.exit(main())
