import sys

from services.labeler.shell import main

sys.exit(main())
