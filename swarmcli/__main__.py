import sys

from swarmcli.main import main

sys.exit(main())
