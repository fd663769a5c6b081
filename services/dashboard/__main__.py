from bus.runner import exit_process
from services.dashboard.shell import main

exit_process(main())
