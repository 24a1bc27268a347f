"""Generate ``dbc/engine.dbc`` from the channel table and the health enums (``canmon.bus.dbcgen``).

    python tools/build/make_dbc.py                 # (re)write dbc/engine.dbc
    python tools/build/make_dbc.py --output X.dbc  # write elsewhere
    python tools/build/make_dbc.py --check         # exit 1 if dbc/engine.dbc is not what this writes
"""

from __future__ import annotations

import sys

from canmon.bus.dbcgen import main

if __name__ == "__main__":
    sys.exit(main())
