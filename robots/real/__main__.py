from bus.runner import exit_process
from robots.real.adapter import main

exit_process(main())
