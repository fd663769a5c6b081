from bus.runner import exit_process
from services.registry.shell import main

exit_process(main())
