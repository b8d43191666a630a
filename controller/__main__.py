import sys

from controller.process import main

sys.exit(main())
