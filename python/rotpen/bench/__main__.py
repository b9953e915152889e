"""``python -m rotpen.bench``: the `rotpen bench` command."""

from . import main

raise SystemExit(main())
