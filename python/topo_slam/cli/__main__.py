"""``python -m topo_slam.cli``: the ``topo-slam`` command line."""

from topo_slam.cli import main

raise SystemExit(main())
