"""`python -m mock_vehicle` runs the mock-vehicle command line."""

import sys

from mock_vehicle.cli import main

sys.exit(main())
