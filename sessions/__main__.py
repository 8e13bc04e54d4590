"""``python -m sessions`` → :func:`sessions.cli.main`."""

from sessions.cli import main

raise SystemExit(main())
