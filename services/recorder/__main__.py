import sys

from services.recorder.app import main

sys.exit(main())
