import sys

from services.fleet_gateway.shell import main

sys.exit(main())
