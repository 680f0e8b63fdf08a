import sys

from igl_tubecorr.cli.main import main

sys.exit(main())
