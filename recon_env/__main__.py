"""``python -m recon_env ...``: the same as the ``recon-env`` command."""

from recon_env.cli import main

raise SystemExit(main())
