import sys

from services.sim.app import main

sys.exit(main())
