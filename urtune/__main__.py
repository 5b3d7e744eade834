"""`python -m urtune` runs the command line."""

from urtune.app.cli import main

raise SystemExit(main())
