"""``python -m services.cli``: the ``magcal`` command (:func:`services.cli.main`).

May import: services.cli.
"""

from services.cli import main

raise SystemExit(main())
