import sys

from services.controller.app import main

sys.exit(main())
