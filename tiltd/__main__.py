"""``python -m tiltd`` runs the CLI."""

from tiltd.cli import main

raise SystemExit(main())
