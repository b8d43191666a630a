import sys

from fr3_bridge.process import main

sys.exit(main())
