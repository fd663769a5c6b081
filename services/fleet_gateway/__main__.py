from bus.runner import exit_process
from services.fleet_gateway.shell import main

exit_process(main())
