import sys
from pathlib import Path

# Tests import their helpers as `support` and the project from the checkout.
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))
