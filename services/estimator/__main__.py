import sys

from services.estimator.app import main

sys.exit(main())
