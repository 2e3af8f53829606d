import sys

from deploy.hosts.inventory.cli import main

sys.exit(main())
