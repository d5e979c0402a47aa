import sys

from planner_server.methods.mstt_visual.cli import main

sys.exit(main())
