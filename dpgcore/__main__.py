"""``python -m dpgcore ...`` is ``dpg-course ...``."""

from dpgcore.cli import main

raise SystemExit(main())
