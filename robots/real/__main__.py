import sys

from robots.real.adapter import main

sys.exit(main())
