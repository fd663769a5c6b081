from bus.runner import exit_process
from services.labeler.shell import main

exit_process(main())
