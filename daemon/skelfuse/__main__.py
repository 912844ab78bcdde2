"""``python -m skelfuse`` is the ``skelfuse`` command."""

from skelfuse.cli import main

raise SystemExit(main())
