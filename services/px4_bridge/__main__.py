import sys

from services.px4_bridge.app import main

sys.exit(main())
